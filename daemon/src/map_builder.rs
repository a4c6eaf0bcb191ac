//! The bus's `map` topic: the SLAM's occupancy grid, rebuilt off the frame path.
//!
//! Ray-casting every keyframe's cloud costs milliseconds per keyframe, far more than a
//! frame's budget, so the SLAM thread only hands out what changed (the keyframe poses,
//! and each keyframe's cloud once, [`viwo_slam::Slam::grid_sources`]) to a worker thread
//! at most once per `[slam.grid] publish_period_s`, and publishes the grid the worker
//! gives back. One grid is in the works at a time: a busy worker makes the SLAM thread
//! skip a period, never wait, and neither side ever blocks on the other (so stopping
//! cannot hang on a full channel).
//!
//! With each grid the worker builds the dense cloud for the bus's `cloud` topic (every
//! keyframe's points at its pose, one per `[slam.grid] publish_cloud_voxel_m` voxel,
//! coarsened to fit [`MAX_CLOUD_POINTS`]), from the same clouds and poses.
//!
//! A grid is rebuilt whole (the poses move with every optimization), so its cost grows
//! with the map: the next job waits at least [`IDLE_PER_BUILD`] times as long as the
//! last build took, which holds the worker to a fifth of a core however large the map
//! (measured with a view client on `viwod --sim`: the worker took 52 % of a core at a
//! 1 s period before this bound).

use std::collections::{HashMap, HashSet};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError};

use nalgebra::Isometry3;
use viwo_bus::{
    BusError, CLOUD_POINT_FLOATS, MAX_CLOUD_POINTS, MAX_MAP_CELLS, MapCloud, MapGrid, Publisher,
};
use viwo_core::time::{Clock, MonotonicClock};
use viwo_slam::db::CloudPoint;
use viwo_slam::map::{Cell, GridConfig, MapPoint3, OccupancyGrid};
use viwo_slam::{GridSources, Slam, SlamError};

/// After a build that took T, the next job is handed over no sooner than this many T
/// after the last one: the worker's share of a core stays at most 1 / (1 + this).
pub const IDLE_PER_BUILD: u64 = 4;

/// A grid the worker built, with what it was built from.
struct Built {
    grid: Result<OccupancyGrid, String>,
    /// The dense cloud and its voxel, m (none when not asked for).
    cloud: Option<(Vec<MapPoint3>, f64)>,
    keyframes: usize,
    newest_t_ns: i64,
    /// How long the build took, ns.
    build_ns: u64,
}

/// The SLAM thread's side of the grid worker.
pub struct MapBuilder {
    period_ns: u64,
    next_ns: u64,
    known: HashSet<u64>,
    last_poses: Vec<(u64, Isometry3<f64>)>,
    to_worker: Option<SyncSender<GridSources>>,
    from_worker: Receiver<Built>,
    /// A job was handed over and its grid not taken back yet.
    in_flight: bool,
    /// The least time between two jobs, from the last build's duration.
    min_gap_ns: u64,
    worker: Option<std::thread::JoinHandle<()>>,
    publisher: Publisher<MapGrid>,
    cloud_publisher: Option<Publisher<MapCloud>>,
    seq: u64,
    cloud_seq: u64,
    /// Grids published.
    pub published: u64,
    /// Clouds published.
    pub clouds_published: u64,
    /// Grids the worker could not build (each named in the log once per message).
    pub failed: u64,
    last_error: Option<String>,
}

impl std::fmt::Debug for MapBuilder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MapBuilder")
            .field("period_ns", &self.period_ns)
            .field("keyframes_known", &self.known.len())
            .field("published", &self.published)
            .field("failed", &self.failed)
            .finish_non_exhaustive()
    }
}

impl MapBuilder {
    /// A builder publishing grids on `publisher` every `cfg.publish_period_s` (none when
    /// 0), and a cloud with each on `cloud_publisher` (when `cfg.publish_cloud_voxel_m`
    /// is not 0).
    ///
    /// # Errors
    ///
    /// The worker thread cannot be started.
    pub fn new(
        cfg: &GridConfig,
        publisher: Publisher<MapGrid>,
        cloud_publisher: Publisher<MapCloud>,
    ) -> std::io::Result<Option<Self>> {
        if cfg.publish_period_s <= 0.0 {
            return Ok(None);
        }
        let (to_worker, rx) = std::sync::mpsc::sync_channel::<GridSources>(1);
        let (tx, from_worker) = std::sync::mpsc::sync_channel::<Built>(1);
        let grid_cfg = cfg.clone();
        let worker = std::thread::Builder::new()
            .name("slam-map".into())
            .spawn(move || worker(&grid_cfg, &rx, &tx))?;
        Ok(Some(MapBuilder {
            period_ns: (cfg.publish_period_s * 1e9) as u64,
            next_ns: 0,
            known: HashSet::new(),
            last_poses: Vec::new(),
            to_worker: Some(to_worker),
            from_worker,
            in_flight: false,
            min_gap_ns: 0,
            worker: Some(worker),
            publisher,
            cloud_publisher: (cfg.publish_cloud_voxel_m > 0.0).then_some(cloud_publisher),
            seq: 0,
            cloud_seq: 0,
            published: 0,
            clouds_published: 0,
            failed: 0,
            last_error: None,
        }))
    }

    /// Publishes a grid the worker finished, and hands the worker the map's changes when
    /// a period has passed and the map changed (new keyframes, or poses moved).
    ///
    /// # Errors
    ///
    /// Reading a keyframe's cloud from the map database, or publishing.
    pub fn poll(&mut self, slam: &Slam, now_ns: u64) -> Result<(), MapBuildError> {
        match self.from_worker.try_recv() {
            Ok(b) => {
                self.in_flight = false;
                self.min_gap_ns = b.build_ns.saturating_mul(IDLE_PER_BUILD + 1);
                self.publish(b)?;
            }
            Err(TryRecvError::Empty) => {}
            Err(TryRecvError::Disconnected) => self.in_flight = false,
        }
        if self.in_flight || now_ns < self.next_ns {
            return Ok(());
        }
        let Some(tx) = &self.to_worker else {
            return Ok(());
        };
        let src = slam.grid_sources(&self.known)?;
        if src.clouds.is_empty() && src.poses == self.last_poses {
            // Nothing new: look again in a second (a period counts from a grid).
            self.next_ns = now_ns.saturating_add(self.period_ns.min(1_000_000_000));
            return Ok(());
        }
        let new: Vec<u64> = src.clouds.iter().map(|(id, _)| *id).collect();
        let poses = src.poses.clone();
        match tx.try_send(src) {
            Ok(()) => {
                self.in_flight = true;
                self.next_ns = now_ns.saturating_add(self.period_ns.max(self.min_gap_ns));
                self.known.extend(new);
                let ids = pose_ids(&poses);
                self.known.retain(|id| ids.contains(id));
                self.last_poses = poses;
            }
            // Not taken yet: the next period takes these changes too.
            Err(TrySendError::Full(_)) => {}
            Err(TrySendError::Disconnected(_)) => {
                tracing::error!("the SLAM's map worker stopped: no more map updates");
                self.to_worker = None;
            }
        }
        Ok(())
    }

    fn publish(&mut self, b: Built) -> Result<(), MapBuildError> {
        let t_ns = b.newest_t_ns.max(0) as u64;
        if let (Some(p), Some((pts, voxel))) = (&self.cloud_publisher, &b.cloud)
            && !pts.is_empty()
        {
            self.cloud_seq += 1;
            let seq = self.cloud_seq;
            p.publish_in_place(|m| {
                fill_cloud(m, pts, *voxel);
                m.seq = seq;
                m.t_host_ns = t_ns;
                m.keyframes = b.keyframes as u32;
            })?;
            self.clouds_published += 1;
        }
        let grid = match b.grid {
            Ok(g) => g,
            Err(e) => {
                self.failed += 1;
                if self.last_error.as_ref() != Some(&e) {
                    tracing::warn!(error = %e, "occupancy grid not published");
                    self.last_error = Some(e);
                }
                return Ok(());
            }
        };
        if grid.width == 0 || grid.height == 0 {
            return Ok(());
        }
        self.seq += 1;
        let seq = self.seq;
        self.publisher.publish_in_place(|m| {
            fill(m, &grid);
            m.seq = seq;
            m.t_host_ns = t_ns;
            m.keyframes = b.keyframes as u32;
        })?;
        self.published += 1;
        Ok(())
    }
}

impl Drop for MapBuilder {
    fn drop(&mut self) {
        // The worker ends when its channel closes; a grid in progress finishes first
        // and goes into the result channel, which is empty while a job is in flight.
        self.to_worker = None;
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

/// What stops a map update.
#[derive(Debug, thiserror::Error)]
pub enum MapBuildError {
    /// A keyframe's cloud could not be read.
    #[error("map update: {0}")]
    Slam(#[from] SlamError),
    /// The grid could not be published.
    #[error("map update: {0}")]
    Bus(#[from] BusError),
}

fn worker(cfg: &GridConfig, rx: &Receiver<GridSources>, tx: &SyncSender<Built>) {
    let mut clouds: HashMap<u64, Vec<CloudPoint>> = HashMap::new();
    let clock = MonotonicClock::new();
    while let Ok(src) = rx.recv() {
        let t0 = clock.now_ns();
        clouds.extend(src.clouds);
        let ids = pose_ids(&src.poses);
        clouds.retain(|id, _| ids.contains(id));
        let nodes = src
            .poses
            .iter()
            .filter_map(|(id, pose)| clouds.get(id).map(|c| (*pose, c.as_slice())));
        let grid = viwo_slam::map::occupancy_grid(cfg, nodes.clone());
        let cloud = (cfg.publish_cloud_voxel_m > 0.0)
            .then(|| dense_cloud(cfg.publish_cloud_voxel_m, cfg.max_range_m, nodes));
        let built = Built {
            grid,
            cloud,
            keyframes: src.poses.len(),
            newest_t_ns: src.newest_t_ns,
            build_ns: clock.now_ns().saturating_sub(t0),
        };
        if tx.send(built).is_err() {
            return;
        }
    }
}

/// Every keyframe's points at its pose, one per voxel of `voxel_m`, or of twice that
/// (again and again) until they fit [`MAX_CLOUD_POINTS`]; with the voxel used.
pub fn dense_cloud<'a>(
    voxel_m: f64,
    max_range_m: f64,
    nodes: impl IntoIterator<Item = (Isometry3<f64>, &'a [CloudPoint])>,
) -> (Vec<MapPoint3>, f64) {
    let mut v = voxel_m;
    let mut pts = viwo_slam::map::point_cloud(v, max_range_m, nodes);
    while pts.len() > MAX_CLOUD_POINTS {
        // The centroids of the finer voxels, binned again: a tenth of the first pass's
        // cost (positions keep their map frame; the range was applied above).
        v *= 2.0;
        let as_cloud: Vec<CloudPoint> = pts
            .iter()
            .map(|p| CloudPoint { p: p.p, rgb: p.rgb })
            .collect();
        pts = viwo_slam::map::point_cloud(
            v,
            f64::INFINITY,
            [(Isometry3::identity(), as_cloud.as_slice())],
        );
    }
    (pts, v)
}

/// Writes `pts` (at most [`MAX_CLOUD_POINTS`] of them) into `m`.
pub fn fill_cloud(m: &mut MapCloud, pts: &[MapPoint3], voxel_m: f64) {
    let n = pts.len().min(MAX_CLOUD_POINTS);
    for (q, p) in m.data.chunks_exact_mut(CLOUD_POINT_FLOATS).zip(&pts[..n]) {
        q[..3].copy_from_slice(&p.p);
        q[3] = MapCloud::pack_rgb(p.rgb);
    }
    m.points = n as u32;
    m.voxel_m = voxel_m;
}

/// The keyframe ids of `poses` (a keyframe merged away or forgotten is no longer there).
fn pose_ids(poses: &[(u64, Isometry3<f64>)]) -> HashSet<u64> {
    poses.iter().map(|(id, _)| *id).collect()
}

/// Writes `g` into `m` as ROS cell values, coarsened by the smallest integer factor that
/// fits [`MAX_MAP_CELLS`] (a coarse cell is occupied if any of its cells is, else free
/// if any is, else unknown).
pub fn fill(m: &mut MapGrid, g: &OccupancyGrid) {
    let mut k = 1usize;
    while g.width.div_ceil(k) * g.height.div_ceil(k) > MAX_MAP_CELLS {
        k += 1;
    }
    let (w, h) = (g.width.div_ceil(k), g.height.div_ceil(k));
    m.width = w as u32;
    m.height = h as u32;
    m.coarsen = k as u32;
    m.resolution_m = g.resolution_m * k as f64;
    m.origin_m = g.origin;
    m.cells[..w * h].fill(MapGrid::UNKNOWN);
    for iy in 0..g.height {
        for ix in 0..g.width {
            let v = match g.get(ix, iy) {
                Cell::Unknown => continue,
                Cell::Free => MapGrid::FREE,
                Cell::Occupied => MapGrid::OCCUPIED,
            };
            let c = &mut m.cells[(iy / k) * w + ix / k];
            if *c != MapGrid::OCCUPIED {
                *c = v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    fn grid(w: usize, h: usize) -> OccupancyGrid {
        OccupancyGrid {
            resolution_m: 0.05,
            origin: [-1.0, 2.0],
            width: w,
            height: h,
            cells: vec![Cell::Unknown; w * h],
        }
    }

    #[test]
    fn cells_keep_their_place_and_ros_values() {
        let mut g = grid(3, 2);
        g.cells[1] = Cell::Free; // (1, 0)
        g.cells[3 + 2] = Cell::Occupied; // (2, 1)
        let mut m: Box<MapGrid> = viwo_bus::boxed_zeroed();
        fill(&mut m, &g);
        assert_eq!((m.width, m.height, m.coarsen), (3, 2, 1));
        assert_eq!(m.origin_m, [-1.0, 2.0]);
        assert_eq!(m.used(), &[-1, 0, -1, -1, -1, 100]);
        assert_eq!(m.counts(), (1, 1));
    }

    #[test]
    fn a_map_too_large_is_coarsened_and_keeps_its_obstacles() {
        let (w, h) = (1500, 900);
        let mut g = grid(w, h);
        g.cells[899 * w + 1499] = Cell::Occupied;
        g.cells[899 * w + 1498] = Cell::Free;
        g.cells[0] = Cell::Free;
        let mut m: Box<MapGrid> = viwo_bus::boxed_zeroed();
        fill(&mut m, &g);
        assert_eq!((m.width, m.height, m.coarsen), (750, 450, 2));
        assert!((m.resolution_m - 0.10).abs() < 1e-12);
        assert!(m.width as usize * m.height as usize <= MAX_MAP_CELLS);
        assert_eq!(m.used()[449 * 750 + 749], MapGrid::OCCUPIED);
        assert_eq!(m.used()[0], MapGrid::FREE);
        assert_eq!(m.counts(), (1, 1));
    }

    #[test]
    fn the_cloud_is_at_the_poses_one_point_per_voxel() {
        // Two keyframes see the same 10 cm cube of points from 1 m apart.
        let cube: Vec<CloudPoint> = (0..1000)
            .map(|i| CloudPoint {
                p: [
                    (i % 10) as f32 * 0.01,
                    (i / 10 % 10) as f32 * 0.01,
                    1.0 + (i / 100) as f32 * 0.01,
                ],
                rgb: [200, 100, 50],
            })
            .collect();
        let a = Isometry3::identity();
        let b = Isometry3::translation(1.0, 0.0, 0.0);
        let (pts, v) = dense_cloud(0.05, 4.0, [(a, cube.as_slice()), (b, cube.as_slice())]);
        assert!((v - 0.05).abs() < 1e-12);
        // 2 × 2 × 2 voxels each (the cube spans 0.00..0.09 and the voxels split at 0.05),
        // plus z 1.00..1.09 splitting at 1.05: 8 per cube.
        assert_eq!(pts.len(), 16, "{pts:?}");
        assert!(pts.iter().all(|p| p.rgb == [200, 100, 50]));
        let right = pts.iter().filter(|p| p.p[0] > 0.5).count();
        assert_eq!(right, 8, "half of the points at the second keyframe's pose");
        let mut m: Box<MapCloud> = viwo_bus::boxed_zeroed();
        fill_cloud(&mut m, &pts, v);
        assert_eq!(m.points, 16);
        let (p, rgb) = m.point(15);
        assert_eq!((p, rgb), (pts[15].p, [200, 100, 50]));
        let (lo, hi) = m.bounds();
        assert!(lo[0] >= 0.0 && hi[0] <= 1.09 && lo[2] >= 1.0 && hi[2] <= 1.09);
    }

    #[test]
    fn a_cloud_too_large_is_sent_at_a_coarser_voxel() {
        // 400 × 400 points 1 cm apart on a 4 m square wall at z = 2 m.
        let wall: Vec<CloudPoint> = (0..160_000)
            .map(|i| CloudPoint {
                p: [
                    -2.0 + (i % 400) as f32 * 0.01,
                    -2.0 + (i / 400) as f32 * 0.01,
                    2.0,
                ],
                rgb: [1, 2, 3],
            })
            .collect();
        let (pts, v) = dense_cloud(0.01, 10.0, [(Isometry3::identity(), wall.as_slice())]);
        assert!(pts.len() <= MAX_CLOUD_POINTS, "{}", pts.len());
        assert!(
            (v - 0.02).abs() < 1e-12,
            "one doubling: 160 000 → 40 000 points, got {v}"
        );
        assert!(pts.len() > 30_000, "{}", pts.len());
    }
}
