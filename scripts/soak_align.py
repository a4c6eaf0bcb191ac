"""Per-minute SLAM error of a `viwod --sim` field log under several alignments.

    python3 scripts/soak_align.py LOG_DIR

Reads the core log files (the SLAM's `/viwo/visual_pose`, the simulator's
`/viwo/sim_truth`, the camera mount from `/tf_static`), moves each camera pose to
base_link and prints per minute the mean/max distance to the truth after aligning the
whole run by: the first minute (SE(3), as `viwo soak`), minutes 10..end, all of it,
each minute on its own (the local shape), and the first minute by yaw and translation
only (4-DoF: roll and pitch come from gravity and are not fitted). Then how the
first-minute and late alignments differ. Tells a map that drifts from an alignment that
the first minute does not pin down (`viwo soak` prints only the first).
Needs: pip install mcap mcap-ros2-support numpy
"""
import glob, sys, math
import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

if len(sys.argv) != 2:
    sys.exit(__doc__)
d = sys.argv[1]
files = sorted(f for f in glob.glob(d + "/*.mcap") if not f.endswith(".camera.mcap"))
statics, vis, tru = {}, [], []
for f in files:
  try:
    with open(f, "rb") as fh:
        r = make_reader(fh, decoder_factories=[DecoderFactory()])
        for sch, ch, msg, m in r.iter_decoded_messages(topics=["/tf_static", "/viwo/visual_pose", "/viwo/sim_truth"]):
            if ch.topic == "/tf_static":
                for t in m.transforms:
                    q = t.transform.rotation; p = t.transform.translation
                    statics[t.child_frame_id] = (t.header.frame_id, np.array([p.x, p.y, p.z]), np.array([q.w, q.x, q.y, q.z]))
            elif ch.topic == "/viwo/visual_pose":
                s = m.header.stamp; p = m.pose.pose.position; q = m.pose.pose.orientation
                vis.append((s.sec * 10**9 + s.nanosec, np.array([p.x, p.y, p.z]), np.array([q.w, q.x, q.y, q.z])))
            elif m.device == 1:
                tru.append((m.t_true_ns, np.array(m.position_m), m.yaw_rad))
  except Exception as e:
    print("skipped", f, type(e).__name__)

def qmat(q):
    w, x, y, z = q
    return np.array([[1-2*(y*y+z*z), 2*(x*y-w*z), 2*(x*z+w*y)], [2*(x*y+w*z), 1-2*(x*x+z*z), 2*(y*z-w*x)], [2*(x*z-w*y), 2*(y*z+w*x), 1-2*(x*x+y*y)]])

# base_link -> camera optical mount
def chain(child):
    R, t = np.eye(3), np.zeros(3)
    while child in statics:
        parent, p, q = statics[child]
        R, t = qmat(q) @ R, qmat(q) @ t + p
        if parent == "base_link":
            return R, t
        child = parent
    return None
mt = chain("camera_color_optical_frame")
Rm, tm = mt
tt = np.array([t for t, _, _ in tru]); tp = np.array([p for _, p, _ in tru])
est, gt, ts = [], [], []
for t, p, q in vis:
    i = np.searchsorted(tt, t)
    if i == 0 or i >= len(tt):
        continue
    a = (t - tt[i-1]) / (tt[i] - tt[i-1])
    g = tp[i-1] * (1 - a) + tp[i] * a
    Rc = qmat(q)
    base = p - Rc @ Rm.T @ tm   # p * mount^-1: R_b = Rc Rm^T, t_b = p - R_b tm
    est.append(base); gt.append(g); ts.append(t)
est, gt, ts = np.array(est), np.array(gt), np.array(ts)
t0 = ts[0]
rel = (ts - t0) / 1e9

def align(mask):
    A, B = est[mask], gt[mask]
    ma, mb = A.mean(0), B.mean(0)
    H = (A - ma).T @ (B - mb)
    U, S, Vt = np.linalg.svd(H)
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, mb - R @ ma

def table(R, t, name):
    e = np.linalg.norm((est @ R.T + t) - gt, axis=1)
    rows = []
    for k in range(int(rel[-1] // 60) + 1):
        m = (rel >= 60 * k) & (rel < 60 * (k + 1))
        if m.sum():
            rows.append(f"{e[m].mean():.3f}/{e[m].max():.3f}")
    print(name, " ".join(rows))

R, t = align(rel < 60); table(R, t, "first-minute aligned:")
R, t = align(rel >= 600); table(R, t, "aligned on 10 min..end:")
R, t = align(rel >= 0); table(R, t, "aligned on all:")
# each minute aligned on itself: the local shape
rows = []
for k in range(int(rel[-1] // 60) + 1):
    m = (rel >= 60 * k) & (rel < 60 * (k + 1))
    if m.sum() > 10:
        R, t = align(m); e = np.linalg.norm((est[m] @ R.T + t) - gt[m], axis=1); rows.append(f"{e.mean():.3f}")
print("each minute on itself:", " ".join(rows))
print(len(est), "visual poses")
R1, t1 = align(rel < 60)
R2, t2 = align(rel >= 600)
Rd = R2 @ R1.T
ang = math.degrees(math.acos(max(-1, min(1, (np.trace(Rd) - 1) / 2))))
yaw = math.degrees(math.atan2(Rd[1, 0], Rd[0, 0]))
print(f"first-minute vs late alignment: rotation {ang:.2f} deg (yaw {yaw:.2f}), translation {np.linalg.norm(t2 - Rd @ t1):.3f} m")
# where the robot is: extent of the path
print("path extent (m):", np.ptp(gt[:, 0]).round(2), np.ptp(gt[:, 1]).round(2))
def align_yaw(mask):
    A, B = est[mask], gt[mask]
    ma, mb = A.mean(0), B.mean(0)
    a, b = (A - ma)[:, :2], (B - mb)[:, :2]
    num = (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum(); den = (a * b).sum()
    th = math.atan2(num, den)
    R = np.array([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0], [0, 0, 1]])
    return R, mb - R @ ma
R, t = align_yaw(rel < 60); table(R, t, "first-minute yaw-aligned (4-DoF):")
R2, t2 = align(rel >= 600)
print("late SE(3) alignment tilt from level (deg):", round(math.degrees(math.acos(min(1, R2[2, 2]))), 3))
e = (est @ R.T + t) - gt
print("4-DoF first-minute: mean |dz| %.3f, mean |dxy| %.3f" % (np.abs(e[:, 2]).mean(), np.linalg.norm(e[:, :2], axis=1).mean()))
