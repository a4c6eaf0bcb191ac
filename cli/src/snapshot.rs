//! `viwo snapshot --out frame.png`: the next camera frame from the bus as a color PNG and
//! a turbo-colormapped depth PNG (`frame_depth.png`), plus a 16-bit depth PNG in mm
//! (`frame_depth16.png`) for tools.

use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use viwo_bus::{Bus, RgbdFrame};
use viwo_core::time::{Clock, MonotonicClock};
use viwo_sim::image_io::{PngSpeed, depth_to_colormap_png, depth_to_png, rgb_to_png};

/// `viwo snapshot`.
#[derive(Debug, clap::Args)]
pub struct SnapshotArgs {
    /// Color image file; depth goes next to it (`<name>_depth.png`, `<name>_depth16.png`).
    #[arg(long, default_value = "frame.png")]
    out: PathBuf,
    /// Wait this long for a frame, s.
    #[arg(long, default_value_t = 5.0)]
    timeout: f64,
}

/// `<stem><suffix>.png` next to `out`.
fn sibling(out: &Path, suffix: &str) -> PathBuf {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    out.with_file_name(format!("{stem}{suffix}.png"))
}

/// Waits up to `timeout_s` for a frame and writes the three images.
pub fn run(ns: &str, args: &SnapshotArgs) -> Result<()> {
    let (out, timeout_s) = (args.out.as_path(), args.timeout);
    let clock = MonotonicClock::new();
    let bus = Bus::open(&format!("viwo-snapshot-{}", std::process::id()), ns)?;
    let sub = bus.subscriber::<RgbdFrame>()?;
    let end = clock.now_ns() + (timeout_s * 1e9) as u64;
    let frame = loop {
        if let Some(f) = sub.recv_sample()? {
            break f;
        }
        if clock.now_ns() >= end {
            bail!(
                "no camera frame in {timeout_s:.1} s (is viwod running with a camera in namespace '{ns}'?)"
            );
        }
        sub.wait(Duration::from_millis(100))?;
    };
    let (w, h) = (frame.width, frame.height);
    let file = |p: &Path| -> Result<BufWriter<std::fs::File>> {
        Ok(BufWriter::new(std::fs::File::create(p).with_context(
            || format!("cannot create {}", p.display()),
        )?))
    };
    rgb_to_png(file(out)?, w, h, frame.rgb(), PngSpeed::Default)?;
    let mm: Vec<u16> = frame
        .depth()
        .iter()
        .map(|&d| {
            (f32::from(d) * frame.depth_scale_m * 1000.0)
                .round()
                .min(65535.0) as u16
        })
        .collect();
    let depth_color = sibling(out, "_depth");
    depth_to_colormap_png(file(&depth_color)?, w, h, &mm, 300, 6000)?;
    let depth16 = sibling(out, "_depth16");
    depth_to_png(
        file(&depth16)?,
        w,
        h,
        &mm,
        PngSpeed::Default,
        &mut Vec::new(),
    )?;
    let valid = mm.iter().filter(|&&d| d > 0).count();
    println!(
        "frame #{} at {:.3} s: {w}×{h}, depth valid {:.1} % → {}, {}, {}",
        frame.seq,
        frame.t_host_ns as f64 / 1e9,
        100.0 * valid as f64 / mm.len().max(1) as f64,
        out.display(),
        depth_color.display(),
        depth16.display()
    );
    Ok(())
}
