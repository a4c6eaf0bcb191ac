//! The SLAM's map database (SQLite) and what is made from it: node data blobs, the
//! occupancy grid, the dense cloud, the exports; and the vocabulary file format.

use std::path::Path;

use nalgebra::Isometry3;
use viwo_slam::db::{CloudPoint, NodeData};
use viwo_slam::map::{self, GridConfig};
use viwo_slam::vocabulary::Vocabulary;
use viwo_slam::{MapDb, Slam, SlamConfig, SlamMode};

use crate::Depth;
use crate::input::Input;

/// The first bytes of every SQLite database file.
pub const SQLITE_MAGIC: &[u8; 16] = b"SQLite format 3\0";
/// The first bytes of a vocabulary file.
pub const VOCABULARY_MAGIC: &[u8; 8] = b"VIWOVOC1";

/// Grids with more cells than this are not written as PNG (time, not correctness).
const MAX_PNG_CELLS: usize = 1 << 20;

/// The grid and the dense cloud of `nodes` with the default settings, written out when
/// small (PNG + YAML, PLY, PCD into `dir`).
fn exports(nodes: &[(Isometry3<f64>, &[CloudPoint])], dir: Option<&Path>, depth: &mut Depth) {
    let cfg = GridConfig::default();
    if let Ok(grid) = map::occupancy_grid(&cfg, nodes.iter().copied()) {
        assert_eq!(grid.cells.len(), grid.width * grid.height, "grid cells");
        let (free, occupied) = grid.counts();
        depth.add("grid_occupied", occupied as u64);
        assert!(free + occupied <= grid.cells.len(), "grid counts");
        if grid.width > 0 && grid.height > 0 {
            let _ = grid.get(grid.width - 1, grid.height - 1);
            let c = grid.centre(0, 0);
            let _ = grid.index_of(c[0], c[1]);
        }
        if let Some(dir) = dir
            && grid.cells.len() <= MAX_PNG_CELLS
        {
            let _ = grid.write_png(&dir.join("grid.png"));
        }
    }
    let pts = map::point_cloud(0.02, cfg.max_range_m, nodes.iter().copied());
    depth.add("cloud_points", pts.len() as u64);
    if let Some(dir) = dir
        && pts.len() <= 100_000
    {
        let _ = map::write_ply(&dir.join("cloud.ply"), &pts);
        let _ = map::write_pcd(&dir.join("cloud.pcd"), &pts);
    }
}

/// Everything `viwo map info` and `viwo map export` read from a map file.
fn read_map(path: &Path, dir: &Path, depth: &mut Depth) {
    let Ok(db) = MapDb::open_read_only(path) else {
        return;
    };
    let _ = db.meta_entries();
    let camera = db.camera();
    let _ = db.data_bytes();
    let _ = db.size_bytes();
    depth.add("links", db.links().map_or(0, |l| l.len() as u64));
    if let Ok(nodes) = db.nodes() {
        depth.add("nodes", nodes.len() as u64);
        for n in nodes.iter().take(64) {
            let _ = db.has_data(n.id);
            let _ = db.node_data(n.id);
        }
        if let Ok(Some((_, t_base_cam))) = camera {
            // `viwo map export --tum`: T_map_base of every node.
            let tcb = t_base_cam.inverse();
            let mut poses: Vec<(i64, Isometry3<f64>)> =
                nodes.iter().map(|n| (n.t_ns, n.pose * tcb)).collect();
            poses.sort_by_key(|(t, _)| *t);
            let _ = map::write_tum(&dir.join("poses.tum"), &poses);
        }
    }
    if let Ok(clouds) = db.node_clouds() {
        let nodes: Vec<(Isometry3<f64>, &[CloudPoint])> =
            clouds.iter().map(|(n, c)| (n.pose, c.as_slice())).collect();
        exports(&nodes, Some(dir), depth);
    }
}

/// The SLAM opening the file as its map in localization mode (as `viwod` does with
/// `slam.mode = "localization"`): every node, its data and the links loaded into
/// working memory, the index and the graph.
fn load_into_slam(path: &Path) -> bool {
    let cfg = SlamConfig {
        mode: SlamMode::Localization,
        map_db: Some(path.to_path_buf()),
        ..SlamConfig::default()
    };
    let k = crate::small_camera();
    Slam::new(cfg, k, Isometry3::identity(), None).is_ok()
}

/// Target `map_db`: the input is a map database file, a node data blob or a vocabulary
/// file.
///
/// Always: [`NodeData::from_bytes`] on the input (what decodes must re-encode to the
/// same bytes) and, when it decodes, its cloud into the occupancy grid and the dense
/// cloud. A SQLite file (`SQLite format 3\0`) is written to a temporary file and read
/// like `viwo map info` and `viwo map export` do ([`MapDb::open_read_only`], meta,
/// camera, nodes, links, node data, grid, cloud, PNG/PLY/PCD/TUM writers), then loaded
/// by the SLAM in localization mode. A vocabulary file (`VIWOVOC1`) is loaded with
/// [`Vocabulary::from_bytes`] and descriptors from the input looked up in it.
pub fn map_db(data: &[u8]) {
    let _ = map_db_depth(data);
}

/// [`map_db`], with how far it got.
pub fn map_db_depth(data: &[u8]) -> Depth {
    let mut depth = Depth::default();
    if let Some(d) = NodeData::from_bytes(data) {
        assert_eq!(
            d.to_bytes(),
            data,
            "NodeData: decode then encode changes the bytes"
        );
        depth.add("node_data", 1);
        exports(
            &[(Isometry3::identity(), d.cloud.as_slice())],
            None,
            &mut depth,
        );
    }
    if data.starts_with(VOCABULARY_MAGIC) {
        if let Ok(v) = Vocabulary::from_bytes(data) {
            let mut input = Input::new(data);
            for _ in 0..16 {
                let d = [input.u64(), input.u64(), input.u64(), input.u64()];
                let w = v.word(&d);
                let _ = v.idf(w);
            }
            depth.add("vocabulary_words", v.words() as u64);
        }
        return depth;
    }
    if !data.starts_with(SQLITE_MAGIC) {
        return depth;
    }
    let Ok(dir) = crate::input::scratch_dir() else {
        return depth;
    };
    let path = dir.path().join("map.db");
    if std::fs::write(&path, data).is_err() {
        return depth;
    }
    read_map(&path, dir.path(), &mut depth);
    depth.add("slam_loaded", u64::from(load_into_slam(&path)));
    depth
}
