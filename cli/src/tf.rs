//! `viwo tf`: the coordinate frame tree as the daemon publishes it.

use std::io::Write;
use std::time::Duration;

use anyhow::{Result, bail};
use viwo_core::time::{Clock, MonotonicClock};

use crate::bus_tools::open_bus;

/// `viwo tf`.
#[derive(Debug, clap::Args)]
pub struct TfArgs {
    /// Listen this long, s.
    #[arg(long, default_value_t = 1.0)]
    wait: f64,
}

/// `viwo tf`: the frame tree as the daemon publishes it (static mounts and the latest
/// time-stamped transforms), with each edge's translation and roll/pitch/yaw.
pub fn run(ns: &str, args: &TfArgs) -> Result<()> {
    let wait_s = args.wait;
    use viwo_bus::{DynamicTransform, StaticTransform};
    use viwo_core::tf::TfTree;
    let clock = MonotonicClock::new();
    let bus = open_bus(ns, "tf")?;
    let statics = bus.subscriber::<StaticTransform>()?;
    let dynamic = bus.subscriber::<DynamicTransform>()?;
    let mut tree = TfTree::new(Default::default());
    let mut latest = std::collections::BTreeMap::new();
    let end = clock.now_ns() + (wait_s * 1e9) as u64;
    let mut problems = Vec::new();
    while clock.now_ns() < end {
        while let Some(StaticTransform(m)) = statics.recv()? {
            if let Err(e) = viwod::tf::apply(&mut tree, &m) {
                problems.push(e.to_string());
            }
            latest.insert(
                (m.parent.as_str().to_string(), m.child.as_str().to_string()),
                m,
            );
        }
        while let Some(DynamicTransform(m)) = dynamic.recv()? {
            if let Err(e) = viwod::tf::apply(&mut tree, &m) {
                problems.push(e.to_string());
            }
            latest.insert(
                (m.parent.as_str().to_string(), m.child.as_str().to_string()),
                m,
            );
        }
        dynamic.wait(Duration::from_millis(100))?;
    }
    let mut out = std::io::stdout().lock();
    if latest.is_empty() {
        writeln!(
            out,
            "no transforms in {wait_s:.1} s (is viwod running in namespace '{ns}'?)"
        )?;
        bail!("no transforms");
    }
    write!(out, "{tree}")?;
    writeln!(out)?;
    writeln!(
        out,
        "{:<28} {:<28} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}  kind",
        "PARENT", "CHILD", "x m", "y m", "z m", "roll°", "pitch°", "yaw°"
    )?;
    for ((p, c), m) in &latest {
        let iso = viwod::tf::isometry(m);
        let (r, pi, y) = iso.rotation.euler_angles();
        let t = iso.translation.vector;
        writeln!(
            out,
            "{p:<28} {c:<28} {:>8.3} {:>8.3} {:>8.3} {:>8.2} {:>8.2} {:>8.2}  {}",
            t.x,
            t.y,
            t.z,
            r.to_degrees(),
            pi.to_degrees(),
            y.to_degrees(),
            if m.is_static != 0 {
                "static"
            } else {
                "dynamic"
            }
        )?;
    }
    for p in problems {
        writeln!(out, "warning: {p}")?;
    }
    Ok(())
}
