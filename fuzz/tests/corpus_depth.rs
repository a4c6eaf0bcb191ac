//! The committed corpus reaches deep: each seed below still gets past the parsers into
//! the code behind them (a changed format or a stricter check would otherwise leave the
//! fuzzers mutating inputs that are refused at the first byte), and every target has its
//! corpus and its cargo-fuzz target.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::path::PathBuf;

/// (target, corpus file, counters of [`viwo_fuzz::Depth`] that must be > 0).
const DEEP: &[(&str, &str, &[&str])] = &[
    ("hi226", "imusol-200hz", &["frames", "published"]),
    ("hi226", "legacy-items", &["frames", "published"]),
    (
        "stm32_serial",
        "encoders-100hz",
        &["messages", "published", "pongs", "heartbeats"],
    ),
    (
        "can_frames",
        "encoders-100hz",
        &["decoded", "driver_frames", "published"],
    ),
    (
        "can_frames",
        "errors-odd-frames",
        &["error_frames", "driver_error_frames"],
    ),
    (
        "log_reader",
        "log-uncompressed",
        &["messages", "clean", "frames"],
    ),
    ("log_reader", "log-zstd", &["messages", "clean", "frames"]),
    ("log_reader", "log-lz4", &["messages", "clean", "frames"]),
    ("log_reader", "log-cut-short", &["messages", "recovered"]),
    ("log_reader", "cdr-viwo-imu", &["cdr_decoded"]),
    (
        "map_db",
        "map-3-nodes",
        &[
            "nodes",
            "links",
            "grid_occupied",
            "cloud_points",
            "slam_loaded",
        ],
    ),
    ("map_db", "node-data", &["node_data", "cloud_points"]),
    ("map_db", "vocabulary-k3-l2", &["vocabulary_words"]),
    (
        "config",
        "viwod.toml",
        &["parsed", "imu_samples", "wheel_samples", "filter_running"],
    ),
    ("config", "minimal-can.toml", &["parsed"]),
    ("config", "problems.toml", &["refused"]),
    (
        "slam_frames",
        "wall-64x48-moving",
        &["tracked", "keyframes"],
    ),
    (
        "slam_frames",
        "wall-64x48-still-odometry",
        &["guesses", "tracked"],
    ),
    (
        "bus_samples",
        "drive-viwo",
        &["outputs", "running", "visual_taken", "commands_forwarded"],
    ),
    ("bus_samples", "hostile-vo-imu", &["outputs", "running"]),
];

fn fuzz_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn the_corpus_reaches_deep() {
    for (target, file, keys) in DEEP {
        let path = fuzz_dir().join("corpus").join(target).join(file);
        let data = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let depth = viwo_fuzz::depth(target).unwrap()(&data);
        for key in *keys {
            assert!(
                depth.get(key) > 0,
                "{target}/{file}: `{key}` is 0, the seed no longer reaches that far: {:?}",
                depth.0
            );
        }
    }
}

#[test]
fn every_target_has_a_corpus_and_a_libfuzzer_target() {
    let manifest = std::fs::read_to_string(fuzz_dir().join("libfuzzer/Cargo.toml")).unwrap();
    for (name, _) in viwo_fuzz::TARGETS {
        assert!(viwo_fuzz::depth(name).is_some(), "{name}: no depth run");
        let corpus = fuzz_dir().join("corpus").join(name);
        assert!(
            std::fs::read_dir(&corpus).is_ok_and(|mut d| d.next().is_some()),
            "{}: empty or missing",
            corpus.display()
        );
        for f in std::fs::read_dir(&corpus).unwrap() {
            let len = f.unwrap().metadata().unwrap().len();
            assert!(len <= 64 * 1024, "{name}: a corpus file of {len} bytes");
        }
        let src = fuzz_dir().join(format!("libfuzzer/fuzz_targets/{name}.rs"));
        let text =
            std::fs::read_to_string(&src).unwrap_or_else(|e| panic!("{}: {e}", src.display()));
        assert!(
            text.contains(&format!("viwo_fuzz::{name}(data)")),
            "{}",
            src.display()
        );
        assert!(
            manifest.contains(&format!("name = \"{name}\"")),
            "fuzz/libfuzzer/Cargo.toml has no [[bin]] {name}"
        );
    }
}
