//! What the two Open3D comparison benches share: the project's Python, and reading the
//! chained trajectory their scripts print (`stamp` and the row-major 4 × 4 pose per
//! frame, then `ms_per_frame MS failures N`).

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix4, Translation3, UnitQuaternion};

/// `$VIWO_PYTHON`, else the venv `scripts/setup.sh` makes at `target/pyenv`.
pub fn python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("VIWO_PYTHON") {
        return Some(p.into());
    }
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/pyenv/bin/python");
    p.is_file().then_some(p)
}

/// The script's output: the poses (stamps read by `stamp`), ms per call, failed calls.
pub fn parse_output(
    text: &str,
    stamp: impl Fn(&str) -> i64,
) -> (Vec<(i64, Isometry3<f64>)>, f64, usize) {
    let (mut out, mut ms, mut fails) = (Vec::new(), f64::NAN, 0);
    for l in text.lines() {
        let v: Vec<&str> = l.split_whitespace().collect();
        if v.first() == Some(&"ms_per_frame") {
            ms = v[1].parse().unwrap();
            fails = v[3].parse().unwrap();
            continue;
        }
        let m: Vec<f64> = v[1..17].iter().map(|x| x.parse().unwrap()).collect();
        let m4 = Matrix4::from_row_slice(&m);
        let r =
            nalgebra::Rotation3::from_matrix_unchecked(m4.fixed_view::<3, 3>(0, 0).into_owned());
        out.push((
            stamp(v[0]),
            Isometry3::from_parts(
                Translation3::new(m4[(0, 3)], m4[(1, 3)], m4[(2, 3)]),
                UnitQuaternion::from_rotation_matrix(&r),
            ),
        ));
    }
    (out, ms, fails)
}
