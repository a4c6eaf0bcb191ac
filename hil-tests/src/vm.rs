//! Running a HIL VM stage script (`vm/run.sh`, `vm/systemd.sh`) from a test: its
//! `HIL-RESULT {json}` lines by step, the guest's output directory (`HIL-OUT DIR`), and
//! the skip rules shared by every stage.
//!
//! A stage boots a VM (a minute or more under emulation, plus apt and a cold build), so
//! it runs only when asked: `VIWO_HIL_VM=1` runs it and reports a skip (no QEMU, no root
//! for apt) without failing; `VIWO_HIL_VM=require` (CI) fails on a skip too.

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use serde_json::Value;

/// Runs `script` (relative to the repository root) and returns its results by step and
/// the output directory, or `None` when the stage is not asked for or was skipped.
/// Panics (the test's failure) on a bad result line, a skip under `require`, or a
/// script that failed.
pub fn run_stage(script: &str) -> Option<(HashMap<String, Value>, PathBuf)> {
    let mode = std::env::var("VIWO_HIL_VM").unwrap_or_default();
    if mode.is_empty() || mode == "0" {
        println!("HIL VM stage skipped: set VIWO_HIL_VM=1 (or =require) to boot the test VM");
        return None;
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut child = Command::new("bash")
        .arg(root.join(script))
        .current_dir(&root)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap_or_else(|e| panic!("run {script}: {e}"));
    let mut results = HashMap::new();
    let mut out_dir = None;
    let mut skip = None;
    for line in BufReader::new(child.stdout.take().unwrap())
        .lines()
        .map_while(Result::ok)
    {
        println!("vm| {line}");
        if let Some(j) = line.split_once("HIL-RESULT ").map(|x| x.1) {
            let v: Value = serde_json::from_str(j.trim())
                .unwrap_or_else(|e| panic!("bad HIL-RESULT line {j}: {e}"));
            let step = v["step"].as_str().unwrap_or("?").to_string();
            results.insert(step, v);
        } else if let Some(d) = line.strip_prefix("HIL-OUT ") {
            out_dir = Some(PathBuf::from(d.trim()));
        } else if let Some(why) = line.strip_prefix("HIL-SKIP ") {
            skip = Some(why.to_string());
        }
    }
    let status = child.wait().expect("stage script exit status");
    if let Some(why) = skip {
        assert_ne!(mode, "require", "HIL VM stage skipped: {why}");
        println!("HIL VM stage SKIPPED: {why}");
        return None;
    }
    println!("\nguest results:");
    let mut steps: Vec<_> = results.iter().collect();
    steps.sort_by_key(|(k, _)| k.as_str());
    for (_, v) in steps {
        println!("  {}", serde_json::to_string_pretty(v).unwrap());
    }
    assert!(
        status.success(),
        "{script} failed ({status}); see the console above"
    );
    Some((results, out_dir.expect("HIL-OUT line")))
}
