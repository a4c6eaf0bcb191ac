//! The map file of a mapping `viwod` against what ends a robot's day badly: SIGKILL
//! (a watchdog, `TimeoutStopSec`, the OOM killer), SIGHUP (the ssh session of a viwod
//! started by hand closed) and a corrupt or foreign map file.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::path::{Path, PathBuf};
use std::time::Duration;

use viwo_core::time::{Clock, MonotonicClock};
use viwo_hil_tests::{Daemon, namespace, parse_hz_summary, viwo};

fn config(dir: &Path, map: &Path) -> PathBuf {
    let p = dir.join("viwod.toml");
    std::fs::write(
        &p,
        format!("[slam]\nmap_db = {:?}\n", map.to_str().unwrap()),
    )
    .unwrap();
    p
}

/// The value after `key` in `viwo map info` output (seconds or a count).
fn field(info: &str, key: &str) -> f64 {
    let line = info
        .lines()
        .find(|l| l.starts_with(key))
        .unwrap_or_else(|| panic!("no `{key}` in:\n{info}"));
    line[key.len()..]
        .split_whitespace()
        .next()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("`{key}` is not a number: {line}"))
}

fn map_info(map: &Path) -> String {
    let (st, out, err) = viwo(&["map", "info", map.to_str().unwrap()], "unused");
    assert!(st.success(), "viwo map info: {err}");
    out
}

fn start_mapping(cfg: &Path, ns: &str, extra: &[&str]) -> Daemon {
    let mut args = vec!["--sim", "--config", cfg.to_str().unwrap()];
    args.extend_from_slice(extra);
    let d = Daemon::spawn(&args, ns);
    assert!(
        d.wait_for_line("slam started", Duration::from_secs(20))
            .is_some(),
        "{:#?}",
        d.lines()
    );
    d
}

#[test]
fn sigkill_while_mapping_loses_at_most_one_checkpoint_and_the_map_reopens() {
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("map.db");
    let cfg = config(dir.path(), &map);
    let clock = MonotonicClock::new();
    let ns = namespace("map-kill");
    let mut d = start_mapping(&cfg, &ns, &[]);
    let t_start = clock.now_ns() as f64 * 1e-9;
    std::thread::sleep(Duration::from_secs(25));
    let t_kill = clock.now_ns() as f64 * 1e-9;
    d.signal(libc::SIGKILL);
    d.wait_exit(Duration::from_secs(10)).expect("killed");
    let info = map_info(&map);
    let (nodes, links, end) = (
        field(&info, "Nodes:"),
        field(&info, "Links:"),
        field(&info, "End:"),
    );
    println!(
        "SIGKILL after {:.1} s of mapping: {nodes} nodes, {links} links, the last {:.2} s before the kill lost",
        t_kill - t_start,
        t_kill - end
    );
    // Checkpoints every 10 s of frames (default `checkpoint_s`); the margin is the
    // keyframe spacing and the SLAM's lag behind the camera on a loaded machine.
    assert!(t_kill - end <= 13.0, "lost {:.1} s:\n{info}", t_kill - end);
    assert!(nodes >= 3.0 && links >= nodes - 1.0, "{info}");
    // The killed map opens and mapping continues into it, with its nodes.
    let ns2 = namespace("map-kill-again");
    let mut d = start_mapping(&cfg, &ns2, &["--duration", "6"]);
    let (st, _) = d.wait_exit(Duration::from_secs(40)).expect("exits");
    assert!(st.success(), "{:#?}", d.lines());
    let again = map_info(&map);
    assert!(field(&again, "Nodes:") > nodes, "{info}\n{again}");
    assert!(field(&again, "End:") > end, "{again}");
}

#[test]
fn sighup_is_a_clean_stop_that_saves_the_map() {
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("map.db");
    let cfg = config(dir.path(), &map);
    let clock = MonotonicClock::new();
    let mut d = start_mapping(&cfg, &namespace("map-hup"), &[]);
    std::thread::sleep(Duration::from_secs(6));
    let t_hup = clock.now_ns() as f64 * 1e-9;
    d.signal(libc::SIGHUP);
    let (st, took) = d.wait_exit(Duration::from_secs(20)).expect("stops");
    assert!(st.success(), "{st:?}: {:#?}", d.lines());
    let info = map_info(&map);
    let end = field(&info, "End:");
    println!(
        "SIGHUP: stopped in {:.2} s, the map ends {:.2} s before the signal",
        took.as_secs_f64(),
        t_hup - end
    );
    // Saved on stop: within the SLAM's lag and one keyframe spacing of the signal,
    // not at a checkpoint 10 s back (there was none yet).
    assert!(t_hup - end < 3.0, "{info}");
}

#[test]
fn a_corrupt_map_is_refused_once_by_name_and_the_daemon_runs_on_without_changing_it() {
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("map.db");
    let mut seed = 0x2545_f491u32;
    let garbage: Vec<u8> = (0..65_536)
        .map(|_| {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed as u8
        })
        .collect();
    std::fs::write(&map, &garbage).unwrap();
    let cfg = config(dir.path(), &map);
    let ns = namespace("map-corrupt");
    let mut d = Daemon::spawn(
        &[
            "--sim",
            "--config",
            cfg.to_str().unwrap(),
            "--duration",
            "8",
        ],
        &ns,
    );
    assert!(
        d.wait_for_line("viwod running", Duration::from_secs(20))
            .is_some(),
        "{:#?}",
        d.lines()
    );
    // The filter runs on: odometry keeps coming.
    let (st, out, err) = viwo(&["hz", "odom_combined", "--duration", "2"], &ns);
    let got = parse_hz_summary(&out).map(|(_, n, _)| n);
    assert!(st.success() && got > Some(100), "{out}{err}");
    let (st, _) = d.wait_exit(Duration::from_secs(40)).expect("exits");
    assert!(st.success(), "{:#?}", d.lines());
    let name = map.display().to_string();
    let refusals: Vec<String> = d
        .lines()
        .into_iter()
        .filter(|l| l.contains(&name) && (l.contains("ERROR") || l.contains("error")))
        .collect();
    assert_eq!(
        refusals.len(),
        1,
        "refused once, naming the file: {refusals:#?}"
    );
    assert!(refusals[0].contains("not a database"), "{}", refusals[0]);
    assert_eq!(std::fs::read(&map).unwrap(), garbage, "left as it was");
    let files: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(files.len(), 2, "no -wal or -shm created: {files:?}");
}
