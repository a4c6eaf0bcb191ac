//! Map outputs from the nodes' decimated clouds placed at their optimized poses: the 2D
//! occupancy grid (depth points between the floor and the robot's height are obstacles,
//! the cells crossed on the way to them and the floor points are free), the dense point
//! cloud (voxel-filtered, PLY or PCD) and the trajectory (TUM).

use std::collections::HashMap;
use std::io::{BufWriter, Write};
use std::path::Path;

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};

use crate::db::CloudPoint;
use crate::error::SlamError;

/// Occupancy grid settings (`[slam.grid]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridConfig {
    /// Cell size, m (default 0.05).
    pub resolution_m: f64,
    /// Points lower than this above the floor are floor (free), m (default 0.05).
    pub min_obstacle_height_m: f64,
    /// Points higher than this are above the robot and ignored, m (default 0.6).
    pub max_obstacle_height_m: f64,
    /// Points farther from the camera are not used, m (default 4.0).
    pub max_range_m: f64,
    /// A cell is occupied with at least this many hits (default 2)…
    pub min_hits: u32,
    /// … and hits ≥ this fraction of the times it was seen through (default 0.3).
    pub hit_ratio: f64,
    /// viwod: rebuild the grid for the bus's `map` topic (and ROS 2's `/map`) at most this
    /// often, and only when the map changed, s (default 1.0; ≥ 1; 0 = never).
    pub publish_period_s: f64,
    /// viwod: the voxel of the bus's `cloud` topic (the live view's `/slam/cloud`), built
    /// with each grid; a cloud of more than 65 536 points goes at a coarser voxel (×2
    /// until it fits), m (default 0.05; 0 = no cloud).
    pub publish_cloud_voxel_m: f64,
}

impl Default for GridConfig {
    fn default() -> Self {
        GridConfig {
            resolution_m: 0.05,
            min_obstacle_height_m: 0.05,
            max_obstacle_height_m: 0.6,
            max_range_m: 4.0,
            min_hits: 2,
            hit_ratio: 0.3,
            publish_period_s: 1.0,
            publish_cloud_voxel_m: 0.05,
        }
    }
}

/// Cell states.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cell {
    /// Never observed.
    Unknown,
    /// Observed free.
    Free,
    /// Occupied.
    Occupied,
}

/// A 2D occupancy grid in the map frame (x, y; z up, floor at z = 0).
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    /// Cell size, m.
    pub resolution_m: f64,
    /// Map coordinates of the lower-left corner of cell (0, 0), m.
    pub origin: [f64; 2],
    /// Cells along x.
    pub width: usize,
    /// Cells along y.
    pub height: usize,
    /// Row-major from the lower-left (row = y index).
    pub cells: Vec<Cell>,
}

impl OccupancyGrid {
    /// The cell at (ix, iy).
    pub fn get(&self, ix: usize, iy: usize) -> Cell {
        self.cells[iy * self.width + ix]
    }

    /// The cell containing map point (x, y), if inside.
    pub fn index_of(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let ix = ((x - self.origin[0]) / self.resolution_m).floor();
        let iy = ((y - self.origin[1]) / self.resolution_m).floor();
        (ix >= 0.0 && iy >= 0.0 && (ix as usize) < self.width && (iy as usize) < self.height)
            .then_some((ix as usize, iy as usize))
    }

    /// Centre of a cell in map coordinates.
    pub fn centre(&self, ix: usize, iy: usize) -> [f64; 2] {
        [
            self.origin[0] + (ix as f64 + 0.5) * self.resolution_m,
            self.origin[1] + (iy as f64 + 0.5) * self.resolution_m,
        ]
    }

    /// Counts of (free, occupied) cells.
    pub fn counts(&self) -> (usize, usize) {
        let f = self.cells.iter().filter(|c| **c == Cell::Free).count();
        let o = self.cells.iter().filter(|c| **c == Cell::Occupied).count();
        (f, o)
    }

    /// Writes a PNG in the ROS map_server convention (occupied 0, free 254, unknown
    /// 205; top row = largest y) and a `.yaml` beside it with resolution and origin.
    pub fn write_png(&self, path: &Path) -> Result<(), SlamError> {
        let io = |source| SlamError::Io {
            path: path.to_path_buf(),
            source,
        };
        let f = std::fs::File::create(path).map_err(io)?;
        let mut enc = png::Encoder::new(BufWriter::new(f), self.width as u32, self.height as u32);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        let mut data = Vec::with_capacity(self.width * self.height);
        for iy in (0..self.height).rev() {
            for ix in 0..self.width {
                data.push(match self.get(ix, iy) {
                    Cell::Occupied => 0u8,
                    Cell::Free => 254,
                    Cell::Unknown => 205,
                });
            }
        }
        let png_err = |e: png::EncodingError| SlamError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::other(e.to_string()),
        };
        let mut w = enc.write_header().map_err(png_err)?;
        w.write_image_data(&data).map_err(png_err)?;
        w.finish().map_err(png_err)?;
        let yaml = path.with_extension("yaml");
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        std::fs::write(
            &yaml,
            format!(
                "image: {name}\nresolution: {}\norigin: [{}, {}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
                self.resolution_m, self.origin[0], self.origin[1]
            ),
        )
        .map_err(|source| SlamError::Io { path: yaml, source })
    }
}

/// The most cells a grid may have (8192 × 8192: 410 m square at 5 cm). A map that spans
/// more is refused by name rather than allocated: a corrupt pose in a map database must
/// not take the process down.
pub const MAX_GRID_CELLS: usize = 8192 * 8192;

/// Points and poses farther than this from the map origin are ignored, m: the integer
/// cell arithmetic stays far from overflow at any resolution the configuration allows.
pub const MAX_GRID_EXTENT_M: f64 = 10_000.0;

/// Builds the occupancy grid from `(T_map_camera, cloud)` of every node.
///
/// # Errors
///
/// A message naming the size when the map spans more than [`MAX_GRID_CELLS`].
pub fn occupancy_grid<'a>(
    cfg: &GridConfig,
    nodes: impl IntoIterator<Item = (Isometry3<f64>, &'a [CloudPoint])>,
) -> Result<OccupancyGrid, String> {
    let res = if cfg.resolution_m.is_finite() {
        cfg.resolution_m.max(0.005)
    } else {
        0.05
    };
    let range = if cfg.max_range_m.is_finite() {
        cfg.max_range_m.min(100.0)
    } else {
        4.0
    };
    let mut hits: HashMap<(i32, i32), (u32, u32)> = HashMap::new();
    let cell = |x: f64, y: f64| ((x / res).floor() as i32, (y / res).floor() as i32);
    let inside = |x: f64, y: f64| x.abs() <= MAX_GRID_EXTENT_M && y.abs() <= MAX_GRID_EXTENT_M;
    for (pose, cloud) in nodes {
        let o = pose.translation.vector;
        if !(inside(o.x, o.y) && o.z.is_finite()) {
            continue;
        }
        let oc = cell(o.x, o.y);
        for cp in cloud {
            let pc =
                nalgebra::Vector3::new(f64::from(cp.p[0]), f64::from(cp.p[1]), f64::from(cp.p[2]));
            let d = pc.norm();
            if !d.is_finite() || d > range {
                continue;
            }
            let p = pose * Point3::from(pc);
            if !p.z.is_finite() || p.z > cfg.max_obstacle_height_m || !inside(p.x, p.y) {
                continue;
            }
            let c = cell(p.x, p.y);
            let obstacle = p.z >= cfg.min_obstacle_height_m;
            // Free space along the ray (Bresenham), excluding the end cell.
            let (mut x, mut y) = oc;
            let (dx, dy) = ((c.0 - x).abs(), -(c.1 - y).abs());
            let (sx, sy) = (if x < c.0 { 1 } else { -1 }, if y < c.1 { 1 } else { -1 });
            let mut err = dx + dy;
            while (x, y) != c {
                hits.entry((x, y)).or_insert((0, 0)).1 += 1;
                let e2 = 2 * err;
                if e2 >= dy {
                    err += dy;
                    x += sx;
                }
                if e2 <= dx {
                    err += dx;
                    y += sy;
                }
            }
            let e = hits.entry(c).or_insert((0, 0));
            if obstacle {
                e.0 += 1;
            } else {
                e.1 += 1;
            }
        }
    }
    if hits.is_empty() {
        return Ok(OccupancyGrid {
            resolution_m: res,
            origin: [0.0, 0.0],
            width: 0,
            height: 0,
            cells: Vec::new(),
        });
    }
    let (mut x0, mut y0, mut x1, mut y1) = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
    for &(x, y) in hits.keys() {
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    let (w, h) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
    if w.checked_mul(h).is_none_or(|n| n > MAX_GRID_CELLS) {
        return Err(format!(
            "the map spans {w} × {h} cells of {res} m ({:.0} m × {:.0} m), more than the \
             {MAX_GRID_CELLS}-cell cap of a grid: a corrupt keyframe pose, or a coarser \
             grid.resolution_m",
            w as f64 * res,
            h as f64 * res
        ));
    }
    let mut cells = vec![Cell::Unknown; w * h];
    for (&(x, y), &(hit, miss)) in &hits {
        let i = (y - y0) as usize * w + (x - x0) as usize;
        cells[i] = if hit >= cfg.min_hits && f64::from(hit) >= cfg.hit_ratio * f64::from(hit + miss)
        {
            Cell::Occupied
        } else if miss > 0 {
            Cell::Free
        } else {
            Cell::Unknown
        };
    }
    Ok(OccupancyGrid {
        resolution_m: res,
        origin: [f64::from(x0) * res, f64::from(y0) * res],
        width: w,
        height: h,
        cells,
    })
}

/// A coloured point of the dense cloud, map frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapPoint3 {
    /// Position, m.
    pub p: [f32; 3],
    /// Colour.
    pub rgb: [u8; 3],
}

/// The dense cloud: every node's points at its pose, one point per `voxel_m` voxel
/// (the centroid and mean colour of the points that fell in it).
pub fn point_cloud<'a>(
    voxel_m: f64,
    max_range_m: f64,
    nodes: impl IntoIterator<Item = (Isometry3<f64>, &'a [CloudPoint])>,
) -> Vec<MapPoint3> {
    let v = voxel_m.max(0.001);
    // Per voxel: sum of positions, sum of colours, count.
    type Acc = ([f64; 3], [u32; 3], u32);
    let mut acc: HashMap<(i32, i32, i32), Acc> = HashMap::new();
    for (pose, cloud) in nodes {
        for cp in cloud {
            let pc =
                nalgebra::Vector3::new(f64::from(cp.p[0]), f64::from(cp.p[1]), f64::from(cp.p[2]));
            if pc.norm() > max_range_m {
                continue;
            }
            let p = pose * Point3::from(pc);
            let key = (
                (p.x / v).floor() as i32,
                (p.y / v).floor() as i32,
                (p.z / v).floor() as i32,
            );
            let e = acc.entry(key).or_insert(([0.0; 3], [0; 3], 0));
            e.0[0] += p.x;
            e.0[1] += p.y;
            e.0[2] += p.z;
            for k in 0..3 {
                e.1[k] += u32::from(cp.rgb[k]);
            }
            e.2 += 1;
        }
    }
    let mut keys: Vec<_> = acc.keys().copied().collect();
    keys.sort_unstable();
    keys.iter()
        .map(|k| {
            let (s, c, n) = acc[k];
            let nf = f64::from(n);
            MapPoint3 {
                p: [(s[0] / nf) as f32, (s[1] / nf) as f32, (s[2] / nf) as f32],
                rgb: [(c[0] / n) as u8, (c[1] / n) as u8, (c[2] / n) as u8],
            }
        })
        .collect()
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> SlamError + '_ {
    move |source| SlamError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes a binary little-endian PLY (x y z float, red green blue uchar).
pub fn write_ply(path: &Path, pts: &[MapPoint3]) -> Result<(), SlamError> {
    let f = std::fs::File::create(path).map_err(io_err(path))?;
    let mut w = BufWriter::new(f);
    write!(
        w,
        "ply\nformat binary_little_endian 1.0\ncomment viwo-slam dense map (map frame, m)\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        pts.len()
    )
    .map_err(io_err(path))?;
    for p in pts {
        for c in p.p {
            w.write_all(&c.to_le_bytes()).map_err(io_err(path))?;
        }
        w.write_all(&p.rgb).map_err(io_err(path))?;
    }
    w.flush().map_err(io_err(path))
}

/// Writes an ASCII PCD (x y z rgb, PCL's packed float colour).
pub fn write_pcd(path: &Path, pts: &[MapPoint3]) -> Result<(), SlamError> {
    let f = std::fs::File::create(path).map_err(io_err(path))?;
    let mut w = BufWriter::new(f);
    write!(
        w,
        "# .PCD v0.7 - viwo-slam dense map\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n",
        n = pts.len()
    )
    .map_err(io_err(path))?;
    for p in pts {
        let rgb = (u32::from(p.rgb[0]) << 16) | (u32::from(p.rgb[1]) << 8) | u32::from(p.rgb[2]);
        writeln!(w, "{} {} {} {}", p.p[0], p.p[1], p.p[2], rgb).map_err(io_err(path))?;
    }
    w.flush().map_err(io_err(path))
}

/// Writes poses as TUM ([`viwo_core::tum::line`]: t in s with nine decimals; negative
/// stamps are written as 0).
pub fn write_tum(path: &Path, poses: &[(i64, Isometry3<f64>)]) -> Result<(), SlamError> {
    let f = std::fs::File::create(path).map_err(io_err(path))?;
    let mut w = BufWriter::new(f);
    for (t, p) in poses {
        w.write_all(viwo_core::tum::line((*t).max(0), p).as_bytes())
            .map_err(io_err(path))?;
    }
    w.flush().map_err(io_err(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wall() -> Vec<CloudPoint> {
        // A camera looking along +z (the optical axis) at a wall 2 m ahead.
        (0..50)
            .map(|i| CloudPoint {
                p: [-0.5 + i as f32 * 0.02, 0.0, 2.0],
                rgb: [0; 3],
            })
            .collect()
    }

    /// The camera 0.3 m up, looking along the map's +x.
    fn at(x: f64, y: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            nalgebra::Translation3::new(x, y, 0.3),
            nalgebra::UnitQuaternion::from_euler_angles(
                -std::f64::consts::FRAC_PI_2,
                0.0,
                -std::f64::consts::FRAC_PI_2,
            ),
        )
    }

    #[test]
    fn corrupt_poses_do_not_overflow_the_grid_or_allocate_it_unbounded() {
        let cfg = GridConfig {
            max_obstacle_height_m: 1.0,
            min_obstacle_height_m: -1.0,
            min_hits: 1,
            ..GridConfig::default()
        };
        let cloud = wall();
        let g = occupancy_grid(&cfg, [(at(0.0, 0.0), cloud.as_slice())]).unwrap();
        assert!(g.counts().1 > 0, "the wall is occupied");
        // A pose at 1e12 m or NaN (a corrupt database row) is left out.
        let nan = at(f64::NAN, 0.0);
        let far = at(1e12, -1e12);
        let g2 = occupancy_grid(
            &cfg,
            [
                (at(0.0, 0.0), cloud.as_slice()),
                (far, cloud.as_slice()),
                (nan, cloud.as_slice()),
            ],
        )
        .unwrap();
        assert_eq!((g2.width, g2.height), (g.width, g.height));
        // Two keyframes 8 km apart: 160 000² cells, refused by name.
        let e = occupancy_grid(
            &cfg,
            [
                (at(0.0, 0.0), cloud.as_slice()),
                (at(8000.0, 8000.0), cloud.as_slice()),
            ],
        )
        .unwrap_err();
        assert!(e.contains("cells") && e.contains("corrupt"), "{e}");
    }
}
