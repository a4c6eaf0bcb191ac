//! The map database (SQLite, rusqlite with the bundled library): long-term memory of the
//! nodes (keyframes) and their links, and the saved map that localization mode reloads.
//!
//! Tables: `meta(key, value)` (format version, intrinsics, extrinsic), `nodes(id, t_ns,
//! weight, pose, data)` (pose = 7 f64: x y z qx qy qz qw; data = [`NodeData`] encoded by
//! [`NodeData::to_bytes`]), `links(from_id, to_id, kind, t, info)`.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix6, Quaternion, Translation3, UnitQuaternion};
use rusqlite::{Connection, OpenFlags, OptionalExtension, params};

use crate::camera::{Distortion, Intrinsics};
use crate::error::SlamError;
use crate::features::{Descriptor, Keypoint};
use crate::graph::{Edge, EdgeKind};
use crate::loop_closure::BowVector;

/// Version of the stored format.
pub const FORMAT_VERSION: i64 = 1;

/// Inserts or updates a node; NULL data keeps the stored data.
const UPSERT_NODE: &str =
    "INSERT INTO nodes (id, t_ns, weight, pose, data) VALUES (?1, ?2, ?3, ?4, ?5)
     ON CONFLICT(id) DO UPDATE SET t_ns = excluded.t_ns, weight = excluded.weight,
     pose = excluded.pose, data = COALESCE(excluded.data, nodes.data)";

/// One point of a node's decimated cloud (camera frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloudPoint {
    /// Position in the node's camera frame, m.
    pub p: [f32; 3],
    /// Colour.
    pub rgb: [u8; 3],
}

/// The heavy part of a node: what working memory holds and long-term memory stores.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NodeData {
    /// Keypoints.
    pub keypoints: Vec<Keypoint>,
    /// Descriptors.
    pub descriptors: Vec<Descriptor>,
    /// Keypoint depth, m (0 = none).
    pub depth_m: Vec<f32>,
    /// Bag-of-words vector.
    pub bow: BowVector,
    /// Decimated point cloud for the maps.
    pub cloud: Vec<CloudPoint>,
}

struct Writer(Vec<u8>);
impl Writer {
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
}

struct Reader<'a> {
    b: &'a [u8],
    o: usize,
}
impl Reader<'_> {
    fn take(&mut self, n: usize) -> Option<&[u8]> {
        let s = self.b.get(self.o..self.o + n)?;
        self.o += n;
        Some(s)
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
    fn f32(&mut self) -> Option<f32> {
        Some(f32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
}

impl NodeData {
    /// Little-endian encoding: counts, then keypoints (x, y, score, depth), descriptors,
    /// BoW entries, cloud points.
    pub fn to_bytes(&self) -> Vec<u8> {
        let n = self.keypoints.len();
        let mut w = Writer(Vec::with_capacity(
            16 + n * 48 + self.bow.len() * 8 + self.cloud.len() * 15,
        ));
        w.u32(n as u32);
        w.u32(self.bow.len() as u32);
        w.u32(self.cloud.len() as u32);
        for (i, k) in self.keypoints.iter().enumerate() {
            w.f32(k.x);
            w.f32(k.y);
            w.f32(k.score);
            w.f32(self.depth_m.get(i).copied().unwrap_or(0.0));
        }
        for d in &self.descriptors {
            for v in d {
                w.0.extend_from_slice(&v.to_le_bytes());
            }
        }
        for &(word, c) in &self.bow {
            w.u32(word);
            w.f32(c);
        }
        for p in &self.cloud {
            for v in p.p {
                w.f32(v);
            }
            w.0.extend_from_slice(&p.rgb);
        }
        w.0
    }

    /// Decodes [`NodeData::to_bytes`]; `None` if the bytes are inconsistent.
    pub fn from_bytes(b: &[u8]) -> Option<NodeData> {
        let mut r = Reader { b, o: 0 };
        let (n, nb, nc) = (r.u32()? as usize, r.u32()? as usize, r.u32()? as usize);
        if b.len() != 12 + n * 16 + n * 32 + nb * 8 + nc * 15 {
            return None;
        }
        let mut d = NodeData::default();
        for _ in 0..n {
            d.keypoints.push(Keypoint {
                x: r.f32()?,
                y: r.f32()?,
                score: r.f32()?,
            });
            d.depth_m.push(r.f32()?);
        }
        for _ in 0..n {
            d.descriptors.push([r.u64()?, r.u64()?, r.u64()?, r.u64()?]);
        }
        for _ in 0..nb {
            d.bow.push((r.u32()?, r.f32()?));
        }
        for _ in 0..nc {
            let p = [r.f32()?, r.f32()?, r.f32()?];
            let c = r.take(3)?;
            d.cloud.push(CloudPoint {
                p,
                rgb: [c[0], c[1], c[2]],
            });
        }
        Some(d)
    }
}

/// A stored node (pose and bookkeeping; the data is loaded separately).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StoredNode {
    /// Id.
    pub id: u64,
    /// Image time, ns.
    pub t_ns: i64,
    /// Rehearsal weight.
    pub weight: u32,
    /// Optimized `T_map_camera`.
    pub pose: Isometry3<f64>,
}

fn pose_bytes(t: &Isometry3<f64>) -> Vec<u8> {
    let v = t.translation.vector;
    let q = t.rotation.quaternion();
    [v.x, v.y, v.z, q.i, q.j, q.k, q.w]
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect()
}

fn pose_from(b: &[u8]) -> Option<Isometry3<f64>> {
    if b.len() != 56 {
        return None;
    }
    let f = |i: usize| b[i * 8..i * 8 + 8].try_into().ok().map(f64::from_le_bytes);
    let q = UnitQuaternion::from_quaternion(Quaternion::new(f(6)?, f(3)?, f(4)?, f(5)?));
    Some(Isometry3::from_parts(
        Translation3::new(f(0)?, f(1)?, f(2)?),
        q,
    ))
}

fn mat_bytes(m: &Matrix6<f64>) -> Vec<u8> {
    m.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn mat_from(b: &[u8]) -> Option<Matrix6<f64>> {
    if b.len() != 288 {
        return None;
    }
    let v: Option<Vec<f64>> = (0..36)
        .map(|i| b[i * 8..i * 8 + 8].try_into().ok().map(f64::from_le_bytes))
        .collect();
    Some(Matrix6::from_column_slice(&v?))
}

/// The map database.
#[derive(Debug)]
pub struct MapDb {
    conn: Connection,
    path: PathBuf,
}

impl MapDb {
    /// Opens (creating if missing) the database at `path`.
    pub fn open(path: &Path) -> Result<MapDb, SlamError> {
        let conn = Connection::open(path).map_err(|source| SlamError::Db {
            path: path.to_path_buf(),
            source,
        })?;
        MapDb::init(conn, path.to_path_buf())
    }

    /// An in-memory database (long-term memory without a map file).
    pub fn in_memory() -> Result<MapDb, SlamError> {
        let p = PathBuf::from(":memory:");
        let conn = Connection::open_in_memory().map_err(|source| SlamError::Db {
            path: p.clone(),
            source,
        })?;
        MapDb::init(conn, p)
    }

    /// Opens an existing map for reading only (inspection and exports): nothing is
    /// created, and the connection refuses writes (`PRAGMA query_only`), so a file that
    /// is not a map is left as it was. Fails naming the file if it is missing, not
    /// SQLite, not a viwo map, or of another format version.
    ///
    /// The connection is read-write at the SQLite level when the file allows it: closing
    /// the last connection of a WAL database then checkpoints it and removes its `-wal`
    /// and `-shm` files, which a strictly read-only connection would leave behind.
    pub fn open_read_only(path: &Path) -> Result<MapDb, SlamError> {
        if !path.is_file() {
            return Err(SlamError::DbFormat {
                path: path.to_path_buf(),
                message: "no such file".into(),
            });
        }
        let db_err = |source| SlamError::Db {
            path: path.to_path_buf(),
            source,
        };
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .or_else(|_| {
            Connection::open_with_flags(
                path,
                OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
            )
        })
        .map_err(db_err)?;
        conn.execute_batch("PRAGMA query_only = ON;")
            .map_err(db_err)?;
        let db = MapDb {
            conn,
            path: path.to_path_buf(),
        };
        let tables = db.tables()?;
        if let Some(t) = ["meta", "nodes", "links"]
            .into_iter()
            .find(|t| !tables.iter().any(|x| x == t))
        {
            return Err(SlamError::DbFormat {
                path: db.path.clone(),
                message: format!("not a viwo-slam map (no `{t}` table)"),
            });
        }
        match db.meta("format_version")? {
            Some(v) if v == FORMAT_VERSION.to_string() => Ok(db),
            v => Err(SlamError::DbFormat {
                path: db.path.clone(),
                message: format!(
                    "format version {}, this build reads {FORMAT_VERSION}",
                    v.as_deref().unwrap_or("missing")
                ),
            }),
        }
    }

    fn init(conn: Connection, path: PathBuf) -> Result<MapDb, SlamError> {
        let db = MapDb { conn, path };
        // Read before any write: a file that is not SQLite, not a map, or of another
        // format version is refused as it is (no WAL switch, no tables added).
        let tables = db.tables()?;
        if !tables.is_empty() {
            if !tables.iter().any(|t| t == "meta") {
                return Err(SlamError::DbFormat {
                    path: db.path.clone(),
                    message: format!(
                        "not a viwo-slam map (tables {}, no `meta`): left as it is",
                        tables.join(", ")
                    ),
                });
            }
            match db.meta("format_version")? {
                Some(v) if v == FORMAT_VERSION.to_string() => {}
                v => {
                    return Err(SlamError::DbFormat {
                        path: db.path.clone(),
                        message: format!(
                            "format version {}, this build reads {FORMAT_VERSION}: map it again (the file is left as it is)",
                            v.as_deref().unwrap_or("missing")
                        ),
                    });
                }
            }
        }
        // The tables and the version in one transaction: a kill while creating a map
        // leaves an empty file, not tables without a version.
        db.conn
            .execute_batch(&format!(
                "PRAGMA journal_mode = WAL;
                 PRAGMA synchronous = NORMAL;
                 BEGIN;
                 CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
                 CREATE TABLE IF NOT EXISTS nodes (id INTEGER PRIMARY KEY, t_ns INTEGER NOT NULL,
                     weight INTEGER NOT NULL, pose BLOB NOT NULL, data BLOB);
                 CREATE TABLE IF NOT EXISTS links (from_id INTEGER NOT NULL, to_id INTEGER NOT NULL,
                     kind INTEGER NOT NULL, t BLOB NOT NULL, info BLOB NOT NULL,
                     PRIMARY KEY (from_id, to_id, kind));
                 INSERT OR IGNORE INTO meta (key, value) VALUES ('format_version', '{FORMAT_VERSION}');
                 COMMIT;"
            ))
            .map_err(|e| db.err(e))?;
        Ok(db)
    }

    /// Names of the tables in the file (fails naming the file if it is not SQLite).
    fn tables(&self) -> Result<Vec<String>, SlamError> {
        let mut st = self
            .conn
            .prepare("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")
            .map_err(|e| self.err(e))?;
        let rows = st
            .query_map([], |r| r.get::<_, String>(0))
            .map_err(|e| self.err(e))?;
        rows.collect::<Result<Vec<_>, _>>().map_err(|e| self.err(e))
    }

    fn err(&self, source: rusqlite::Error) -> SlamError {
        SlamError::Db {
            path: self.path.clone(),
            source,
        }
    }

    /// The file (or `:memory:`).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A metadata value.
    pub fn meta(&self, key: &str) -> Result<Option<String>, SlamError> {
        self.conn
            .query_row("SELECT value FROM meta WHERE key = ?1", params![key], |r| {
                r.get(0)
            })
            .optional()
            .map_err(|e| self.err(e))
    }

    /// Every metadata entry, by key.
    pub fn meta_entries(&self) -> Result<Vec<(String, String)>, SlamError> {
        let mut st = self
            .conn
            .prepare("SELECT key, value FROM meta ORDER BY key")
            .map_err(|e| self.err(e))?;
        let rows = st
            .query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?)))
            .map_err(|e| self.err(e))?;
        rows.map(|r| r.map_err(|e| self.err(e))).collect()
    }

    /// Sets a metadata value.
    pub fn set_meta(&self, key: &str, value: &str) -> Result<(), SlamError> {
        self.conn
            .execute(
                "INSERT INTO meta (key, value) VALUES (?1, ?2)
                 ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                params![key, value],
            )
            .map(|_| ())
            .map_err(|e| self.err(e))
    }

    /// Stores the camera and extrinsic the map was made with.
    pub fn set_camera(&self, k: &Intrinsics, t_base_cam: &Isometry3<f64>) -> Result<(), SlamError> {
        self.set_meta(
            "intrinsics",
            &format!(
                "{} {} {} {} {} {} {}",
                k.width, k.height, k.fx, k.fy, k.cx, k.cy, k.depth_scale_m
            ),
        )?;
        // Its own key: maps written before distortion was modelled stay readable.
        let c = k.distortion.coefficients();
        self.set_meta(
            "distortion",
            &format!(
                "{} {} {} {} {} {}",
                if k.distortion.is_none() {
                    "none"
                } else {
                    k.distortion.ros_name()
                },
                c[0],
                c[1],
                c[2],
                c[3],
                c[4]
            ),
        )?;
        let v = t_base_cam.translation.vector;
        let q = t_base_cam.rotation.quaternion();
        self.set_meta(
            "t_base_camera",
            &format!("{} {} {} {} {} {} {}", v.x, v.y, v.z, q.i, q.j, q.k, q.w),
        )
    }

    /// The stored camera, if any.
    pub fn camera(&self) -> Result<Option<(Intrinsics, Isometry3<f64>)>, SlamError> {
        let (Some(k), Some(t)) = (self.meta("intrinsics")?, self.meta("t_base_camera")?) else {
            return Ok(None);
        };
        let bad = || SlamError::DbFormat {
            path: self.path.clone(),
            message: "unreadable intrinsics or t_base_camera in meta".into(),
        };
        let kv: Vec<f64> = k
            .split_whitespace()
            .filter_map(|s| s.parse().ok())
            .collect();
        let tv: Vec<f64> = t
            .split_whitespace()
            .filter_map(|s| s.parse().ok())
            .collect();
        if kv.len() != 7 || tv.len() != 7 {
            return Err(bad());
        }
        let intr = Intrinsics {
            width: kv[0] as u32,
            height: kv[1] as u32,
            fx: kv[2],
            fy: kv[3],
            cx: kv[4],
            cy: kv[5],
            depth_scale_m: kv[6],
            distortion: match self.meta("distortion")? {
                None => Distortion::None,
                Some(d) => {
                    let mut it = d.split_whitespace();
                    let model = it.next().unwrap_or("none");
                    let c: Vec<f64> = it.filter_map(|s| s.parse().ok()).collect();
                    let c: [f64; 5] = c.try_into().map_err(|_| bad())?;
                    Distortion::from_ros(if model == "none" { "" } else { model }, c)
                        .ok_or_else(bad)?
                }
            },
        };
        let q = UnitQuaternion::from_quaternion(Quaternion::new(tv[6], tv[3], tv[4], tv[5]));
        Ok(Some((
            intr,
            Isometry3::from_parts(Translation3::new(tv[0], tv[1], tv[2]), q),
        )))
    }

    /// Writes a node (pose, weight and, if given, its data).
    pub fn put_node(&self, n: &StoredNode, data: Option<&NodeData>) -> Result<(), SlamError> {
        let blob = data.map(NodeData::to_bytes);
        self.conn
            .execute(
                UPSERT_NODE,
                params![
                    n.id as i64,
                    n.t_ns,
                    i64::from(n.weight),
                    pose_bytes(&n.pose),
                    blob
                ],
            )
            .map(|_| ())
            .map_err(|e| self.err(e))
    }

    /// Updates the poses of many nodes in one transaction.
    pub fn put_poses(&mut self, poses: &[(u64, Isometry3<f64>, u32)]) -> Result<(), SlamError> {
        let path = self.path.clone();
        let e = |source| SlamError::Db {
            path: path.clone(),
            source,
        };
        let tx = self.conn.transaction().map_err(e)?;
        {
            let mut st = tx
                .prepare("UPDATE nodes SET pose = ?2, weight = ?3 WHERE id = ?1")
                .map_err(e)?;
            for (id, p, w) in poses {
                st.execute(params![*id as i64, pose_bytes(p), i64::from(*w)])
                    .map_err(e)?;
            }
        }
        tx.commit().map_err(e)
    }

    /// Bytes of node data stored (the features, words and clouds of long-term memory).
    pub fn data_bytes(&self) -> Result<u64, SlamError> {
        self.conn
            .query_row(
                "SELECT COALESCE(SUM(LENGTH(data)), 0) FROM nodes",
                [],
                |r| r.get::<_, i64>(0),
            )
            .map(|v| v.max(0) as u64)
            .map_err(|e| self.err(e))
    }

    /// Replaces a stored node's data (nothing if the node is not stored).
    pub fn replace_data(&self, id: u64, data: &NodeData) -> Result<(), SlamError> {
        self.conn
            .execute(
                "UPDATE nodes SET data = ?2 WHERE id = ?1",
                params![id as i64, data.to_bytes()],
            )
            .map(|_| ())
            .map_err(|e| self.err(e))
    }

    /// Whether a node has its data stored.
    pub fn has_data(&self, id: u64) -> Result<bool, SlamError> {
        self.conn
            .query_row(
                "SELECT data IS NOT NULL FROM nodes WHERE id = ?1",
                params![id as i64],
                |r| r.get::<_, bool>(0),
            )
            .optional()
            .map(|v| v.unwrap_or(false))
            .map_err(|e| self.err(e))
    }

    /// A node's data.
    pub fn node_data(&self, id: u64) -> Result<Option<NodeData>, SlamError> {
        let blob: Option<Option<Vec<u8>>> = self
            .conn
            .query_row(
                "SELECT data FROM nodes WHERE id = ?1",
                params![id as i64],
                |r| r.get(0),
            )
            .optional()
            .map_err(|e| self.err(e))?;
        match blob.flatten() {
            None => Ok(None),
            Some(b) => NodeData::from_bytes(&b)
                .map(Some)
                .ok_or_else(|| SlamError::DbFormat {
                    path: self.path.clone(),
                    message: format!("node {id}: data blob is corrupt"),
                }),
        }
    }

    /// Every node (without data), by id.
    pub fn nodes(&self) -> Result<Vec<StoredNode>, SlamError> {
        let mut st = self
            .conn
            .prepare("SELECT id, t_ns, weight, pose FROM nodes ORDER BY id")
            .map_err(|e| self.err(e))?;
        let rows = st
            .query_map([], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, i64>(1)?,
                    r.get::<_, i64>(2)?,
                    r.get::<_, Vec<u8>>(3)?,
                ))
            })
            .map_err(|e| self.err(e))?;
        let mut out = Vec::new();
        for row in rows {
            let (id, t_ns, w, p) = row.map_err(|e| self.err(e))?;
            let pose = pose_from(&p).ok_or_else(|| SlamError::DbFormat {
                path: self.path.clone(),
                message: format!("node {id}: bad pose blob"),
            })?;
            out.push(StoredNode {
                id: id as u64,
                t_ns,
                weight: w.clamp(0, i64::from(u32::MAX)) as u32,
                pose,
            });
        }
        Ok(out)
    }

    /// Every node with the decimated cloud of its stored data (`T_map_camera` and points
    /// in the camera frame, as [`crate::map::point_cloud`] and
    /// [`crate::map::occupancy_grid`] take them). Nodes without data have no cloud.
    pub fn node_clouds(&self) -> Result<Vec<(StoredNode, Vec<CloudPoint>)>, SlamError> {
        let mut out = Vec::new();
        for n in self.nodes()? {
            let cloud = self.node_data(n.id)?.map(|d| d.cloud).unwrap_or_default();
            out.push((n, cloud));
        }
        Ok(out)
    }

    /// Replaces every stored link.
    pub fn put_links(&mut self, edges: &[Edge]) -> Result<(), SlamError> {
        self.save_graph(&[], edges, &[])
    }

    /// Writes a whole map state in one transaction: every node's pose and weight (and
    /// its data where given; a node given without data keeps what is stored), and the
    /// links, which replace the stored ones; the nodes of `deleted` are removed. A kill
    /// during the save leaves the previous state (SQLite rolls the unfinished
    /// transaction back), never a mix of the two.
    pub fn save_graph(
        &mut self,
        nodes: &[(StoredNode, Option<&NodeData>)],
        edges: &[Edge],
        deleted: &[u64],
    ) -> Result<(), SlamError> {
        let path = self.path.clone();
        let e = |source| SlamError::Db {
            path: path.clone(),
            source,
        };
        let tx = self.conn.transaction().map_err(e)?;
        {
            let mut st = tx.prepare(UPSERT_NODE).map_err(e)?;
            for (n, data) in nodes {
                st.execute(params![
                    n.id as i64,
                    n.t_ns,
                    i64::from(n.weight),
                    pose_bytes(&n.pose),
                    data.map(NodeData::to_bytes)
                ])
                .map_err(e)?;
            }
        }
        {
            let mut st = tx.prepare("DELETE FROM nodes WHERE id = ?1").map_err(e)?;
            for id in deleted {
                st.execute(params![*id as i64]).map_err(e)?;
            }
        }
        tx.execute("DELETE FROM links", []).map_err(e)?;
        {
            let mut st = tx
                .prepare(
                    "INSERT OR REPLACE INTO links (from_id, to_id, kind, t, info) VALUES (?1, ?2, ?3, ?4, ?5)",
                )
                .map_err(e)?;
            for l in edges.iter().filter(|l| l.kind != EdgeKind::Localization) {
                st.execute(params![
                    l.from as i64,
                    l.to as i64,
                    l.kind.code(),
                    pose_bytes(&l.t),
                    mat_bytes(&l.info)
                ])
                .map_err(e)?;
            }
        }
        tx.commit().map_err(e)
    }

    /// Every stored link.
    pub fn links(&self) -> Result<Vec<Edge>, SlamError> {
        let mut st = self
            .conn
            .prepare("SELECT from_id, to_id, kind, t, info FROM links ORDER BY from_id, to_id")
            .map_err(|e| self.err(e))?;
        let rows = st
            .query_map([], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, i64>(1)?,
                    r.get::<_, i64>(2)?,
                    r.get::<_, Vec<u8>>(3)?,
                    r.get::<_, Vec<u8>>(4)?,
                ))
            })
            .map_err(|e| self.err(e))?;
        let mut out = Vec::new();
        for row in rows {
            let (a, b, k, t, i) = row.map_err(|e| self.err(e))?;
            let bad = || SlamError::DbFormat {
                path: self.path.clone(),
                message: format!("link {a}→{b}: unreadable"),
            };
            out.push(Edge {
                from: a as u64,
                to: b as u64,
                t: pose_from(&t).ok_or_else(bad)?,
                info: mat_from(&i).ok_or_else(bad)?,
                kind: EdgeKind::from_code(k).ok_or_else(bad)?,
            });
        }
        Ok(out)
    }

    /// File size on disk, bytes (0 in memory).
    pub fn size_bytes(&self) -> u64 {
        std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
        let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .map(|p| {
                let name = p.file_name().unwrap().to_string_lossy().into_owned();
                (name, std::fs::read(&p).unwrap())
            })
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_newer_format_a_foreign_database_and_garbage_are_refused_and_left_as_they_are() {
        let dir = tempfile::tempdir().unwrap();
        // A map of another format version, closed cleanly (rollback journal, no WAL).
        let newer = dir.path().join("newer.db");
        let c = Connection::open(&newer).unwrap();
        c.execute_batch(
            "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
             INSERT INTO meta VALUES ('format_version', '2');",
        )
        .unwrap();
        drop(c);
        // Some other program's database.
        let foreign = dir.path().join("foreign.db");
        let c = Connection::open(&foreign).unwrap();
        c.execute_batch("CREATE TABLE photos (id INTEGER);")
            .unwrap();
        drop(c);
        // Not SQLite at all.
        let garbage = dir.path().join("garbage.db");
        let mut seed = 7u32;
        let bytes: Vec<u8> = (0..65_536)
            .map(|_| {
                seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (seed >> 24) as u8
            })
            .collect();
        std::fs::write(&garbage, &bytes).unwrap();
        let before = snapshot(dir.path());
        for (p, want) in [
            (&newer, "format version 2, this build reads 1"),
            (&foreign, "not a viwo-slam map (tables photos, no `meta`)"),
            (&garbage, "garbage.db"),
        ] {
            let e = MapDb::open(p).unwrap_err().to_string();
            assert!(e.contains(want), "{e}");
            assert!(e.contains(&p.display().to_string()), "names the file: {e}");
        }
        assert_eq!(
            snapshot(dir.path()),
            before,
            "no file changed, none created"
        );
    }

    #[test]
    fn a_new_map_gets_its_tables_and_version_and_reopens() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("map.db");
        drop(MapDb::open(&p).unwrap());
        let db = MapDb::open(&p).unwrap();
        assert_eq!(db.meta("format_version").unwrap().as_deref(), Some("1"));
        drop(db);
        assert!(MapDb::open_read_only(&p).is_ok());
    }

    #[test]
    fn save_graph_writes_data_once_keeps_it_without_and_deletes_nodes() {
        let mut db = MapDb::in_memory().unwrap();
        let node = |id: u64, x: f64| StoredNode {
            id,
            t_ns: id as i64,
            weight: 1,
            pose: Isometry3::translation(x, 0.0, 0.0),
        };
        let d = NodeData {
            keypoints: vec![
                Keypoint {
                    x: 1.0,
                    y: 2.0,
                    score: 3.0
                };
                3
            ],
            descriptors: vec![[1, 2, 3, 4]; 3],
            depth_m: vec![1.0; 3],
            ..NodeData::default()
        };
        let link = Edge {
            from: 1,
            to: 2,
            t: Isometry3::translation(1.0, 0.0, 0.0),
            info: Matrix6::identity(),
            kind: EdgeKind::Neighbor,
        };
        db.save_graph(
            &[(node(1, 0.0), Some(&d)), (node(2, 1.0), Some(&d))],
            std::slice::from_ref(&link),
            &[],
        )
        .unwrap();
        db.save_graph(&[(node(1, 0.5), None)], &[], &[2]).unwrap();
        let nodes = db.nodes().unwrap();
        assert_eq!(nodes.len(), 1);
        assert_eq!(nodes[0].pose.translation.x, 0.5);
        assert_eq!(db.node_data(1).unwrap(), Some(d));
        assert!(db.links().unwrap().is_empty());
    }
}
