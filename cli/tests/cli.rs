//! The `viwo` binary's offline commands.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::process::Command;

fn viwo(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_viwo"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn check_config_accepts_the_shipped_config_and_lists_every_problem_of_a_broken_one() {
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/viwod.toml");
    let (code, out, err) = viwo(&["check-config", shipped]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.ends_with(": OK\n"), "{out}");

    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        "[imu]\nbaudd = 1\nrate_hz = -5.0\n[stm32]\nbaud = \"x\"\n",
    )
    .unwrap();
    let (code, _out, err) = viwo(&["check-config", bad.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    for key in [
        "line 2: imu.baudd",
        "line 5: stm32.baud",
        "imu.rate_hz",
        "imu.port",
        "stm32.port",
    ] {
        assert!(err.contains(key), "missing {key} in:\n{err}");
    }
}

#[test]
fn decode_hi226_of_the_vendor_vector() {
    // HiPNUC's example frame (../shared/protocols/hi226.md) kept in the repo.
    let hex = include_str!("data/hi226_vendor_frame.hex");
    let bytes: Vec<u8> = hex
        .split_whitespace()
        .map(|h| u8::from_str_radix(h, 16).unwrap())
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let cap = dir.path().join("cap.bin");
    let mut data = b"noise".to_vec();
    data.extend(&bytes);
    std::fs::write(&cap, &data).unwrap();
    let (code, out, err) = viwo(&["decode", "hi226", cap.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.lines().next().unwrap()).unwrap();
    assert_eq!(v["time_ms"], 1840392);
    assert_eq!(v["temp_c"], 35);
    assert_eq!(v["status"], "0x1508");
    assert_eq!(v["offset"], 5);
    assert!((v["acc_g"][0].as_f64().unwrap() + 0.220615).abs() < 1e-5);
    assert!((v["quat_wxyz"][3].as_f64().unwrap() - 0.860223).abs() < 1e-5);
    assert!(err.contains("1 frames, 0 CRC errors"), "{err}");
}

#[test]
fn hz_without_a_daemon_says_so() {
    let (code, out, _err) = viwo(&[
        "--namespace",
        &format!("cli-empty-{}", std::process::id()),
        "hz",
        "imu",
        "--duration",
        "0.3",
    ]);
    assert_eq!(code, 1);
    assert!(out.contains("no messages"), "{out}");
}

/// The lines of `text` whose first field parses as a number, as rows of numbers.
fn numeric_rows(text: &str) -> Vec<Vec<f64>> {
    text.lines()
        .filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            l.split_whitespace()
                .map(|v| v.parse::<f64>().unwrap_or(f64::NAN))
                .collect()
        })
        .collect()
}

/// The number after `key` on the first line of `text` that contains it.
fn number_after(text: &str, key: &str) -> f64 {
    let line = text
        .lines()
        .find(|l| l.contains(key))
        .unwrap_or_else(|| panic!("no `{key}` in:\n{text}"));
    let rest = &line[line.find(key).unwrap() + key.len()..];
    rest.split_whitespace()
        .next()
        .and_then(|v| {
            v.trim_matches(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-'))
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("no number after `{key}` in {line:?}"))
}

/// `viwo sim generate` → `viwo eval slam --mode viwo --map` → `viwo map info` →
/// `viwo map export --ply --grid`: the closed loop of the daemon over a short dataset
/// (the first 20 s of the S-path: a straight and half of the first turn, so the SE(3)
/// alignment of the APE is well posed), at 320 × 240 and 15 fps to keep it short.
#[test]
fn eval_slam_on_a_generated_dataset_then_map_info_and_export() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    let ds = p("ds");
    let (code, out, err) = viwo(&[
        "sim",
        "generate",
        "--trajectory",
        "s-path",
        "--duration",
        "20",
        "--resolution",
        "320x240",
        "--fps",
        "15",
        "--out",
        &ds,
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let frames =
        numeric_rows(&std::fs::read_to_string(dir.path().join("ds/associations.txt")).unwrap())
            .len();
    assert!(frames >= 290, "{frames} frames generated");

    let (est, map) = (p("est.tum"), p("map.db"));
    let (code, out, err) = viwo(&[
        "eval",
        "slam",
        "--dataset",
        &ds,
        "--mode",
        "viwo",
        "--out",
        &est,
        "--map",
        &map,
        "--quiet",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    println!("{out}");
    // The estimate: one pose per frame, finite, in time order, unit quaternions, and
    // base_link on the floor within the S-path's 6 m × 2 m (the map frame is the start
    // pose): z ≈ 0 and rotations about z only (an optical-frame pose turns about y).
    let rows = numeric_rows(&std::fs::read_to_string(&est).unwrap());
    assert!(
        rows.len() * 100 >= frames * 95,
        "{} poses for {frames} frames",
        rows.len()
    );
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r.len(), 8, "row {i}: {r:?}");
        assert!(r.iter().all(|v| v.is_finite()), "row {i}: {r:?}");
        let qn = (r[4] * r[4] + r[5] * r[5] + r[6] * r[6] + r[7] * r[7]).sqrt();
        assert!((qn - 1.0).abs() < 1e-6, "row {i}: |q| = {qn}");
        assert!(
            r[1].abs() < 8.0 && r[2].abs() < 4.0 && r[3].abs() < 0.05,
            "row {i}: {r:?}"
        );
        assert!(
            r[4].abs() < 0.02 && r[5].abs() < 0.02,
            "row {i}: tilted {r:?}"
        );
        if i > 0 {
            assert!(r[0] > rows[i - 1][0], "row {i}: stamps out of order");
        }
    }
    let tracked = number_after(&out, "tracked");
    assert!(
        tracked * 100.0 >= 95.0 * frames as f64,
        "tracked {tracked} of {frames}"
    );
    assert!(number_after(&out, "keyframes:") >= 5.0, "{out}");
    let ms = number_after(&out, "time: SLAM");
    assert!(ms.is_finite() && ms > 0.0, "{out}");
    // APE against the dataset's groundtruth.txt, SE(3)-aligned: 0.0095 m measured with
    // this seed (0.014 and 0.013 m with seeds 2 and 3). A run that loses tracking for a
    // few seconds scores 0.3 m.
    assert!(out.contains("groundtruth.txt"), "{out}");
    let slam_line = out
        .lines()
        .find(|l| l.trim_start().starts_with("slam "))
        .unwrap_or_else(|| panic!("no APE line in:\n{out}"));
    assert!(slam_line.contains("SE(3) aligned"), "{slam_line}");
    let ape = number_after(slam_line, "rmse");
    assert!(
        ape.is_finite() && ape > 0.0 && ape < 0.025,
        "APE {ape} m: {slam_line}"
    );

    interrupted_run_keeps_what_was_done(&ds, dir.path(), frames);

    let (code, info, err) = viwo(&["map", "info", &map]);
    assert_eq!(code, 0, "{info}{err}");
    println!("{info}");
    let nodes = number_after(&info, "Nodes:");
    assert!(nodes >= 5.0, "{info}");
    assert_eq!(
        number_after(&info, "neighbor:"),
        nodes - 1.0,
        "a chain of keyframes: {info}"
    );
    assert!(info.contains("320x240"), "{info}");
    assert!(number_after(&info, "Cloud points:") > 0.0, "{info}");

    let (ply, grid) = (p("map.ply"), p("grid"));
    let (code, out, err) = viwo(&["map", "export", &map, "--ply", &ply, "--grid", &grid]);
    assert_eq!(code, 0, "{out}{err}");
    let bytes = std::fs::read(&ply).unwrap();
    let end = b"end_header\n";
    let h = bytes
        .windows(end.len())
        .position(|w| w == end)
        .expect("PLY header")
        + end.len();
    let header = std::str::from_utf8(&bytes[..h]).unwrap();
    assert!(
        header.starts_with("ply\nformat binary_little_endian 1.0\n"),
        "{header}"
    );
    let n = number_after(header, "element vertex") as usize;
    assert!(n > 1000, "{n} points");
    assert_eq!(
        bytes.len() - h,
        n * 15,
        "3 floats + 3 colour bytes per point"
    );
    open3d_reads(&ply, n);
    let png = std::fs::read(dir.path().join("grid.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 100);
    let yaml = std::fs::read_to_string(dir.path().join("grid.yaml")).unwrap();
    assert!(
        yaml.contains("image: grid.png") && yaml.contains("resolution: 0.05"),
        "{yaml}"
    );
}

/// Open3D reads the exported PLY with all `n` points and their colours. Skipped without
/// the project venv's open3d, unless `VIWO_REQUIRE_CROSSCHECK=1` (the test command).
fn open3d_reads(ply: &str, n: usize) {
    let require = std::env::var("VIWO_REQUIRE_CROSSCHECK").is_ok_and(|v| v == "1");
    let py = std::env::var_os("VIWO_PYTHON").map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/pyenv/bin/python"),
        std::path::PathBuf::from,
    );
    let o = Command::new(&py)
        .arg("-c")
        .arg("import sys, open3d as o3d; p = o3d.io.read_point_cloud(sys.argv[1]); print(len(p.points), p.has_colors())")
        .arg(ply)
        .output();
    let missing = match &o {
        Err(e) => Some(format!("{}: {e}", py.display())),
        Ok(o)
            if !o.status.success()
                && String::from_utf8_lossy(&o.stderr).contains("No module named") =>
        {
            Some(format!("{} has no open3d", py.display()))
        }
        Ok(_) => None,
    };
    if let Some(why) = missing {
        assert!(
            !require,
            "VIWO_REQUIRE_CROSSCHECK=1 but {why} (scripts/setup.sh installs it)"
        );
        eprintln!("SKIPPED the Open3D check: {why}");
        return;
    }
    let o = o.unwrap();
    assert!(
        o.status.success(),
        "open3d: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(out.trim(), format!("{n} True"), "Open3D read {out}");
    println!("Open3D read the exported PLY: {n} points with colours");
}

/// Ctrl-C during `viwo eval slam`: exit 130 after writing the estimate, the summary and
/// the map of the frames processed until then.
fn interrupted_run_keeps_what_was_done(ds: &str, dir: &std::path::Path, frames: usize) {
    use std::io::BufRead;
    let est = dir.join("cut.tum");
    let map = dir.join("cut.db");
    let mut child = Command::new(env!("CARGO_BIN_EXE_viwo"))
        .args(["eval", "slam", "--dataset", ds, "--mode", "viwo", "--quiet"])
        .arg("--out")
        .arg(&est)
        .arg("--map")
        .arg(&map)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The start line comes once the handler is installed, just before the first frame.
    let mut err = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    err.read_line(&mut line).unwrap();
    assert!(line.contains("Ctrl-C stops"), "{line}");
    let pid = libc::pid_t::try_from(child.id()).unwrap();
    // SAFETY: kill(2) on our own child's pid, which has not been waited for yet.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGINT) }, 0);
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut err, &mut rest).unwrap();
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(130), "{stdout}{rest}");
    assert!(rest.contains("interrupted after"), "{rest}");
    let done = number_after(&rest, "interrupted after") as usize;
    let rows = numeric_rows(&std::fs::read_to_string(&est).unwrap()).len();
    println!("interrupted: {done} of {frames} frames processed, {rows} poses written");
    assert!(done >= 1 && done < frames, "{rest}");
    assert!(rows >= 1 && rows <= done, "{rows} poses for {done} frames");
    assert!(
        stdout.contains(&format!("from {done} of the {frames} frames")),
        "{stdout}"
    );
    let (code, info, err) = viwo(&["map", "info", map.to_str().unwrap()]);
    assert_eq!(code, 0, "{info}{err}");
    assert!(number_after(&info, "Nodes:") >= 1.0, "{info}");
}

#[test]
fn log_tools_name_a_file_that_is_not_a_log() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("notes.mcap");
    std::fs::write(&bad, "not a log\n").unwrap();
    let bad = bad.to_str().unwrap();
    for args in [
        &["log", "info", bad][..],
        &["replay", "--pipeline", bad],
        &["replay", bad],
    ] {
        let (code, out, err) = viwo(args);
        assert_eq!(code, 1, "{args:?}: {out}{err}");
        assert!(
            err.contains(bad) && err.contains("not an MCAP log"),
            "{args:?}: {err}"
        );
    }
    let missing = dir.path().join("gone.mcap");
    let (code, _, err) = viwo(&["replay", "--pipeline", missing.to_str().unwrap()]);
    assert_eq!(code, 1);
    // the OS error once, after the file name
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
    assert!(err.contains("gone.mcap"), "{err}");
}

#[test]
fn eval_slam_and_map_info_name_the_missing_or_malformed_input() {
    let dir = tempfile::tempdir().unwrap();
    let est = dir.path().join("est.tum");
    let missing = dir.path().join("no-such-dataset");
    let (code, _out, err) = viwo(&[
        "eval",
        "slam",
        "--dataset",
        missing.to_str().unwrap(),
        "--out",
        est.to_str().unwrap(),
    ]);
    assert_ne!(code, 0);
    assert!(err.contains(missing.to_str().unwrap()), "{err}");
    assert!(!est.exists());

    // A directory with a dataset.toml but no camera.
    let bad = dir.path().join("bad");
    std::fs::create_dir(&bad).unwrap();
    std::fs::write(bad.join("dataset.toml"), "[dataset]\nseed = 1\n").unwrap();
    let (code, _out, err) = viwo(&[
        "eval",
        "slam",
        "--dataset",
        bad.to_str().unwrap(),
        "--out",
        est.to_str().unwrap(),
    ]);
    assert_ne!(code, 0);
    let toml = bad.join("dataset.toml");
    assert!(
        err.contains(toml.to_str().unwrap()) && err.contains("[camera]"),
        "{err}"
    );

    let (code, _out, err) = viwo(&["map", "info", missing.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert!(err.contains(missing.to_str().unwrap()), "{err}");
    assert!(!missing.exists(), "map info must not create a map");
    // Not a map: refused, and left unchanged.
    let other = dir.path().join("other.db");
    std::fs::write(&other, "not sqlite").unwrap();
    let (code, _out, err) = viwo(&["map", "info", other.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert!(err.contains(other.to_str().unwrap()), "{err}");
    assert_eq!(std::fs::read(&other).unwrap(), b"not sqlite");
}

/// Issue 17, item 1: a log whose camera_info says 2³¹×2³¹ made `viwo replay --pipeline`
/// size the SLAM's buffers by it and abort ("memory allocation of … bytes failed",
/// exit 134). Now it is refused by name with exit 1; the same log with a usable
/// camera_info gets past the camera check.
#[test]
fn replay_pipeline_refuses_a_bogus_camera_info_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let bogus = viwo_fuzz::seeds::log_with_camera_info(&dir.path().join("bogus"), 1 << 31, 1 << 31)
        .unwrap();
    let (code, out, err) = viwo(&["replay", "--pipeline", bogus.to_str().unwrap()]);
    assert_eq!(code, 1, "exit status {code}\n{out}{err}");
    assert!(!err.contains("memory allocation"), "{err}");
    assert!(
        err.contains("2147483648") && err.contains("camera_info"),
        "the refusal names the camera_info and its size: {err}"
    );
    // control: the same log with a camera_info the SLAM can use gets past that check
    // (its tiny images then do not match it: another refusal, later)
    let good = viwo_fuzz::seeds::log_with_camera_info(&dir.path().join("good"), 640, 480).unwrap();
    let (code, out, err) = viwo(&["replay", "--pipeline", good.to_str().unwrap()]);
    assert!(!err.contains("camera_info:"), "exit {code}\n{out}{err}");
}
