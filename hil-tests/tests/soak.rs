//! A short soak of `viwod --sim` at its defaults through `viwo soak`, across the first
//! return to the start (61 s), where the map used to jump and the error went to metres:
//! the endurance acceptance's per-minute bounds on the SLAM's error (0.05 m mean, 0.15 m
//! max, aligned on the first minute only) and on the fused pose in the map (0.10 m
//! mean); the rates, ages, RSS and CPU printed, not asserted (the machine is shared).
//! Measured here on 2f48e01: SLAM 0.0055 / 0.0058 / 0.0062 m mean and at most 0.0179 m
//! in the three rows, fused at most 0.0056 m mean. The long soaks (30 min, three
//! trajectories) are run by hand: `viwo soak --duration 1800 --log-dir DIR --out DIR`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use viwo_hil_tests::{bin, namespace, viwo};

#[test]
fn two_and_a_half_minutes_of_viwod_sim_stay_on_the_map_across_the_first_loop() {
    let ns = namespace("soak");
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("out");
    let viwod = bin("viwod");
    let (st, out, err) = viwo(
        &[
            "soak",
            "--duration",
            "150",
            "--interval",
            "60",
            "--align",
            "60",
            "--viwod",
            viwod.to_str().unwrap(),
            "--max-slam-mean",
            "0.05",
            "--max-slam-max",
            "0.15",
            "--max-fused-mean",
            "0.10",
            "--out",
            out_dir.to_str().unwrap(),
        ],
        &ns,
    );
    println!("{out}");
    let log = std::fs::read_to_string(out_dir.join("viwod.log")).unwrap_or_default();
    assert!(
        st.success(),
        "soak failed ({st:?}):\n{out}\n{err}\nviwod log (last lines):\n{}",
        log.lines()
            .rev()
            .take(40)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect::<Vec<_>>()
            .join("\n")
    );
    let csv = std::fs::read_to_string(out_dir.join("soak.csv")).unwrap();
    // Header and the rows 0–60, 60–120 and 120–150 s, each with an error computed.
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 3, "{csv}");
    for r in &rows {
        let f: Vec<&str> = r.split(',').collect();
        let slam_mean: f64 = f[2].parse().unwrap();
        assert!(slam_mean.is_finite(), "{r}");
    }
    assert!(out_dir.join("soak.svg").exists());
}
