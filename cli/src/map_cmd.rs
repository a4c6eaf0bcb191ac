//! `viwo map info` and `viwo map export`: the SLAM's SQLite map ([`viwo_slam::MapDb`]),
//! opened read-only, summarized like `ros2 bag info`, and exported as a dense point cloud
//! (PLY / PCD), an occupancy grid (PNG + YAML, the map_server convention) and the keyframe
//! trajectory (TUM), all from the stored nodes at their optimized poses.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use nalgebra::Isometry3;
use viwo_slam::MapDb;
use viwo_slam::db::{CloudPoint, StoredNode};
use viwo_slam::graph::EdgeKind;
use viwo_slam::map;

/// Arguments of `viwo map export`.
/// `viwo map`.
#[derive(Debug, clap::Subcommand)]
pub enum MapCmd {
    /// Nodes, links by kind, time span, camera, size (like `ros2 bag info`).
    Info {
        /// The map database.
        #[arg(value_name = "MAP.db")]
        map: PathBuf,
    },
    /// Dense cloud (PLY/PCD), occupancy grid (PNG + YAML), keyframe trajectory (TUM).
    Export(ExportArgs),
}

/// `viwo map ...`.
pub fn run(cmd: &MapCmd) -> Result<()> {
    match cmd {
        MapCmd::Info { map } => info(map),
        MapCmd::Export(a) => export(a),
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct ExportArgs {
    /// The map database.
    #[arg(value_name = "MAP.db")]
    pub map: PathBuf,
    /// Dense coloured cloud, binary PLY (map frame, m).
    #[arg(long, value_name = "FILE")]
    pub ply: Option<PathBuf>,
    /// Dense coloured cloud, ASCII PCD (PCL's packed rgb).
    #[arg(long, value_name = "FILE")]
    pub pcd: Option<PathBuf>,
    /// Occupancy grid: PREFIX.png and PREFIX.yaml (map_server: occupied 0, free 254,
    /// unknown 205; resolution and origin in the YAML).
    #[arg(long, value_name = "PREFIX")]
    pub grid: Option<PathBuf>,
    /// Keyframe trajectory, `T_map_base` at the optimized poses, TUM.
    #[arg(long, value_name = "FILE")]
    pub tum: Option<PathBuf>,
    /// SLAM configuration whose `cloud_voxel_m` and `[grid]` to use (as for
    /// `viwo eval slam --config`; default: the built-in defaults).
    #[arg(long, value_name = "SLAM.toml")]
    pub config: Option<PathBuf>,
    /// Voxel of the dense cloud, m (overrides the config's `cloud_voxel_m`).
    #[arg(long, value_name = "M")]
    pub voxel: Option<f64>,
}

fn open(path: &Path) -> Result<MapDb> {
    if !path.exists() {
        bail!("map {} does not exist", path.display());
    }
    Ok(MapDb::open_read_only(path)?)
}

/// `T_map_base` of every node (the nodes store `T_map_camera`).
fn base_poses(nodes: &[StoredNode], t_base_cam: &Isometry3<f64>) -> Vec<(i64, Isometry3<f64>)> {
    let tcb = t_base_cam.inverse();
    let mut v: Vec<_> = nodes.iter().map(|n| (n.t_ns, n.pose * tcb)).collect();
    v.sort_by_key(|(t, _)| *t);
    v
}

fn human_bytes(b: u64) -> String {
    const UNITS: [&str; 4] = ["B", "KiB", "MiB", "GiB"];
    let mut v = b as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{b} B")
    } else {
        format!("{v:.1} {}", UNITS[u])
    }
}

fn secs(t_ns: i64) -> String {
    format!("{:.3} s", t_ns as f64 * 1e-9)
}

/// Runs `viwo map info`.
fn info(path: &Path) -> Result<()> {
    let db = open(path)?;
    let clouds = db.node_clouds()?;
    let links = db.links()?;
    let meta = db.meta_entries()?;
    let camera = db.camera()?;
    let mut size = db.size_bytes();
    let wal = PathBuf::from(format!("{}-wal", path.display()));
    let wal_size = std::fs::metadata(&wal).map(|m| m.len()).unwrap_or(0);
    size += wal_size;

    let mut out = std::io::stdout().lock();
    let w = &mut out;
    writeln!(w, "{:<18}{}", "File:", path.display())?;
    let wal_note = if wal_size > 0 {
        format!(" (with {} not yet checkpointed)", human_bytes(wal_size))
    } else {
        String::new()
    };
    writeln!(w, "{:<18}{}{wal_note}", "Size:", human_bytes(size))?;
    let version = meta
        .iter()
        .find(|(k, _)| k == "format_version")
        .map_or("?", |(_, v)| v.as_str());
    writeln!(w, "{:<18}{version}", "Format version:")?;
    let with_data = clouds.iter().filter(|(_, c)| !c.is_empty()).count();
    writeln!(
        w,
        "{:<18}{} ({} with a cloud)",
        "Nodes:",
        clouds.len(),
        with_data
    )?;
    if let (Some(first), Some(last)) = (
        clouds.iter().map(|(n, _)| n.t_ns).min(),
        clouds.iter().map(|(n, _)| n.t_ns).max(),
    ) {
        writeln!(w, "{:<18}{}", "Start:", secs(first))?;
        writeln!(w, "{:<18}{}", "End:", secs(last))?;
        // Stamps from a corrupt file can be anything: no wrapped negative durations.
        match last.checked_sub(first) {
            Some(d) => writeln!(w, "{:<18}{}", "Duration:", secs(d))?,
            None => writeln!(w, "{:<18}out of range (corrupt node stamps)", "Duration:")?,
        }
        let ids = (
            clouds.iter().map(|(n, _)| n.id).min().unwrap_or(0),
            clouds.iter().map(|(n, _)| n.id).max().unwrap_or(0),
        );
        writeln!(w, "{:<18}{}–{}", "Node ids:", ids.0, ids.1)?;
    }
    if let Some((_, t_base_cam)) = &camera {
        let nodes: Vec<StoredNode> = clouds.iter().map(|(n, _)| *n).collect();
        let poses = base_poses(&nodes, t_base_cam);
        let length: f64 = poses
            .windows(2)
            .map(|p| (p[1].1.translation.vector - p[0].1.translation.vector).norm())
            .sum();
        writeln!(
            w,
            "{:<18}{length:.2} m (keyframes, base_link)",
            "Path length:"
        )?;
        if !poses.is_empty() {
            let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for (_, p) in &poses {
                for k in 0..3 {
                    lo[k] = lo[k].min(p.translation.vector[k]);
                    hi[k] = hi[k].max(p.translation.vector[k]);
                }
            }
            writeln!(
                w,
                "{:<18}x {:.2}…{:.2}, y {:.2}…{:.2}, z {:.2}…{:.2} m",
                "Extent:", lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]
            )?;
        }
    }
    writeln!(w, "{:<18}{}", "Links:", links.len())?;
    for (kind, name) in [
        (EdgeKind::Neighbor, "neighbor"),
        (EdgeKind::Loop, "loop"),
        (EdgeKind::Proximity, "proximity"),
        (EdgeKind::Localization, "localization"),
    ] {
        let n = links.iter().filter(|l| l.kind == kind).count();
        if n > 0 || kind != EdgeKind::Localization {
            writeln!(w, "  {:<16}{n}", format!("{name}:"))?;
        }
    }
    let points: usize = clouds.iter().map(|(_, c)| c.len()).sum();
    writeln!(
        w,
        "{:<18}{points} (decimated per node, before the voxel filter)",
        "Cloud points:"
    )?;
    match &camera {
        Some((k, t)) => {
            writeln!(
                w,
                "{:<18}{}x{}, fx {:.2} fy {:.2} cx {:.2} cy {:.2}, depth {} m/unit",
                "Camera:", k.width, k.height, k.fx, k.fy, k.cx, k.cy, k.depth_scale_m
            )?;
            let v = t.translation.vector;
            let q = t.rotation.quaternion();
            writeln!(
                w,
                "{:<18}t [{:.3}, {:.3}, {:.3}] m, q xyzw [{:.4}, {:.4}, {:.4}, {:.4}]",
                "T_base_camera:", v.x, v.y, v.z, q.i, q.j, q.k, q.w
            )?;
        }
        None => writeln!(w, "{:<18}none stored", "Camera:")?,
    }
    let keys: Vec<&str> = meta.iter().map(|(k, _)| k.as_str()).collect();
    writeln!(w, "{:<18}{}", "Meta keys:", keys.join(", "))?;
    Ok(())
}

/// The grid's PNG path of a `--grid` prefix (`map` or `map.png` → `map.png`).
fn grid_png(prefix: &Path) -> PathBuf {
    if prefix.extension().is_some_and(|e| e == "png") {
        prefix.to_path_buf()
    } else {
        PathBuf::from(format!("{}.png", prefix.display()))
    }
}

/// Runs `viwo map export`.
fn export(args: &ExportArgs) -> Result<()> {
    if args.ply.is_none() && args.pcd.is_none() && args.grid.is_none() && args.tum.is_none() {
        bail!("nothing to export: give --ply, --pcd, --grid and/or --tum");
    }
    let cfg = match &args.config {
        Some(p) => {
            // Only the map outputs' settings are used: not the mode or the map file.
            let (mut c, prefix) = crate::slam_cmd::read_slam_config(p)?;
            c.mode = viwo_slam::SlamMode::Mapping;
            crate::slam_cmd::validated(c, prefix, p)?
        }
        None => viwo_slam::SlamConfig::default(),
    };
    let voxel = args.voxel.unwrap_or(cfg.cloud_voxel_m);
    if !(voxel.is_finite() && voxel > 0.0 && voxel < 1.0) {
        bail!("--voxel {voxel}: must be in (0, 1) m");
    }
    let db = open(&args.map)?;
    let clouds = db.node_clouds()?;
    if clouds.is_empty() {
        bail!("map {} has no nodes: nothing to export", args.map.display());
    }
    let nodes = || {
        clouds
            .iter()
            .map(|(n, c)| (n.pose, c.as_slice() as &[CloudPoint]))
    };
    let mut out = std::io::stdout().lock();
    if args.ply.is_some() || args.pcd.is_some() {
        let pts = map::point_cloud(voxel, cfg.grid.max_range_m, nodes());
        if pts.is_empty() {
            eprintln!(
                "viwo: {}: the nodes hold no cloud points; the cloud is empty",
                args.map.display()
            );
        }
        if let Some(p) = &args.ply {
            map::write_ply(p, &pts)?;
            writeln!(
                out,
                "{}: {} points (voxel {voxel} m)",
                p.display(),
                pts.len()
            )?;
        }
        if let Some(p) = &args.pcd {
            map::write_pcd(p, &pts)?;
            writeln!(
                out,
                "{}: {} points (voxel {voxel} m)",
                p.display(),
                pts.len()
            )?;
        }
    }
    if let Some(prefix) = &args.grid {
        let grid = map::occupancy_grid(&cfg.grid, nodes())
            .map_err(|e| anyhow::anyhow!("map {}: {e}", args.map.display()))?;
        if grid.width == 0 || grid.height == 0 {
            bail!(
                "map {}: no cloud points in the grid's height band: no occupancy grid",
                args.map.display()
            );
        }
        let png = grid_png(prefix);
        grid.write_png(&png)?;
        let (free, occupied) = grid.counts();
        writeln!(
            out,
            "{} + {}: {}×{} cells of {} m, origin ({:.2}, {:.2}) m, {free} free, {occupied} occupied",
            png.display(),
            png.with_extension("yaml").display(),
            grid.width,
            grid.height,
            grid.resolution_m,
            grid.origin[0],
            grid.origin[1]
        )?;
    }
    if let Some(p) = &args.tum {
        let (_, t_base_cam) = db.camera()?.with_context(|| {
            format!(
                "map {}: no camera mount (meta t_base_camera) to give base_link poses",
                args.map.display()
            )
        })?;
        let stored: Vec<StoredNode> = clouds.iter().map(|(n, _)| *n).collect();
        let poses = base_poses(&stored, &t_base_cam);
        map::write_tum(p, &poses)?;
        writeln!(
            out,
            "{}: {} keyframe poses (base_link)",
            p.display(),
            poses.len()
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_prefix_and_sizes() {
        assert_eq!(grid_png(Path::new("out/map")), PathBuf::from("out/map.png"));
        assert_eq!(grid_png(Path::new("map.png")), PathBuf::from("map.png"));
        assert_eq!(
            grid_png(Path::new("maps/v1.2")),
            PathBuf::from("maps/v1.2.png")
        );
        assert_eq!(human_bytes(512), "512 B");
        assert_eq!(human_bytes(3 * 1024 * 1024 / 2), "1.5 MiB");
    }
}
