//! `viwo eval slam` on real Kinect frames as TUM RGB-D publishes them (rgb.txt,
//! depth.txt, groundtruth.txt; the fr1 preset's calibration and lens distortion; no IMU,
//! camera-only `vo`), from `../shared/datasets/tum_rgbd`: the first 8 s of fr1_rpy
//! (hand-held roll, pitch and yaw over a desk) and 19 frames of fr1_plant (every third
//! frame of a sweep around a plant). The bounds guard what was measured (slam/README.md);
//! they are not the acceptance targets, which the full-sequence runs report.
//!
//! The data is not copied into the repository (148 MB): without `../shared` the test
//! prints SKIPPED, and fails under `VIWO_REQUIRE_CROSSCHECK=1` (the test command).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

fn data(name: &str) -> Option<PathBuf> {
    let p = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/datasets/tum_rgbd"
    ))
    .join(name);
    if p.join("rgb.txt").is_file() {
        return Some(p);
    }
    assert!(
        std::env::var("VIWO_REQUIRE_CROSSCHECK").as_deref() != Ok("1"),
        "VIWO_REQUIRE_CROSSCHECK=1 but {} is missing",
        p.display()
    );
    eprintln!("SKIPPED: {} not found", p.display());
    None
}

/// (tracked %, APE RMSE of the SLAM trajectory in m, the summary) of a run.
fn eval(dir: &Path) -> (f64, f64, String) {
    let name = dir.file_name().unwrap().to_string_lossy().to_string();
    let out_dir = std::env::temp_dir().join(format!("viwo-tum-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&out_dir).unwrap();
    let est = out_dir.join(format!("{name}.tum"));
    let out = Command::new(env!("CARGO_BIN_EXE_viwo"))
        .args(["eval", "slam", "--camera", "tum-fr1", "--mode", "vo", "-q"])
        .arg("--dataset")
        .arg(dir)
        .arg("--out")
        .arg(&est)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{stdout}");
    let num_after = |key: &str, line_start: &str| -> f64 {
        let line = stdout
            .lines()
            .find(|l| l.trim_start().starts_with(line_start))
            .unwrap_or_else(|| panic!("no `{line_start}` line in\n{stdout}"));
        let rest = &line[line
            .find(key)
            .unwrap_or_else(|| panic!("no {key} in {line}"))
            + key.len()..];
        rest.trim_start_matches([' ', '('])
            .split([' ', '%', ','])
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let tracked_pct: f64 = {
        let line = stdout.lines().find(|l| l.starts_with("frames:")).unwrap();
        let i = line.find('(').unwrap();
        line[i + 1..].split(' ').next().unwrap().parse().unwrap()
    };
    let rmse = num_after("rmse", "slam ");
    // The estimate is a TUM file of the camera's poses that evo reads too.
    let rows = std::fs::read_to_string(&est).unwrap().lines().count();
    assert!(rows > 10, "{rows} rows in {}", est.display());
    let _ = std::fs::remove_dir_all(&out_dir);
    (tracked_pct, rmse, stdout)
}

#[test]
fn fr1_rpy_first_8_s_as_published() {
    let Some(dir) = data("fr1_rpy_first8s") else {
        return;
    };
    let (tracked, rmse, out) = eval(&dir);
    assert!(out.contains("from 240 of the 240 frames"), "{out}");
    assert!(tracked >= 99.0, "tracked {tracked} %");
    assert!(rmse < 0.05, "APE {rmse} m");
}

#[test]
fn fr1_plant_19_as_published() {
    let Some(dir) = data("fr1_plant_19") else {
        return;
    };
    let (tracked, rmse, out) = eval(&dir);
    assert!(out.contains("from 19 of the 19 frames"), "{out}");
    // 19 ground-truth poses interpolated at the depth stamps, 16 ms from the colour
    // ones: every pose pairs within TUM's 20 ms.
    assert!(out.contains("(19 pairs"), "{out}");
    // Six of the frames are blurred swings that only dense alignment places.
    assert!(tracked >= 100.0, "tracked {tracked} %");
    assert!(rmse < 0.04, "APE {rmse} m");
}
