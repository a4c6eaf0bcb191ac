#!/usr/bin/env python3
"""A Foxglove WebSocket client for viwod's live view (`hil-tests/tests/view.rs`).

Connects with the subprotocol `foxglove.sdk.v1`, reads `serverInfo` and `advertise`,
subscribes to every channel for SECONDS and decodes each message: CDR with the ROS 2
decoder of `mcap-ros2-support` built from the advertised schema, JSON as JSON, JPEG with
Pillow, PointCloud2 data with numpy. Then, as a late joiner on a second connection,
subscribes to `/map`, `/slam/cloud` and `/tf_static` only and records what it gets
within 3 s. Writes a JSON summary to OUT.

    client.py URL OUT [--seconds S] [--channels N] [--stall-at S --stall-s S] [--no-late]

With --stall-at, the client stops reading STALL-S seconds after the first STALL-AT
seconds of messages (a client on a stalled link): the server must drop its messages, not
hold anyone up. The stall's start and end (CLOCK_MONOTONIC, the bus's clock) are in OUT.
"""

import argparse
import asyncio
import io
import json
import socket
import struct
import time

import numpy as np
import websockets
from mcap_ros2._dynamic import generate_dynamic
from PIL import Image

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


async def handshake(ws, want_channels):
    """serverInfo, then advertisements until at least WANT_CHANNELS and 0.5 s without more."""
    info, channels = None, {}
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            msg = await asyncio.wait_for(ws.recv(), 0.5)
        except asyncio.TimeoutError:
            if info is not None and len(channels) >= want_channels:
                break
            continue
        if isinstance(msg, str):
            m = json.loads(msg)
            if m["op"] == "serverInfo":
                info = m
            elif m["op"] == "advertise":
                for c in m["channels"]:
                    channels[c["id"]] = c
    return info, channels


def decoder_of(c):
    if c["encoding"] == "cdr":
        return generate_dynamic(c["schemaName"], c["schema"])[c["schemaName"]]
    if c["encoding"] == "json":
        return lambda b: json.loads(b)
    raise ValueError(f"{c['topic']}: unknown encoding {c['encoding']}")


def grid_summary(m):
    data = list(m.data)
    cells = np.array(data, dtype=np.int64)
    return {
        "occupied_index_sum": int(np.nonzero(cells == 100)[0].sum()),
        "stamp_ns": stamp_ns(m.header), "frame_id": m.header.frame_id,
        "width": m.info.width, "height": m.info.height, "resolution": m.info.resolution,
        "origin": [m.info.origin.position.x, m.info.origin.position.y],
        "free": sum(1 for v in data if v == 0),
        "occupied": sum(1 for v in data if v == 100),
        "unknown": sum(1 for v in data if v == -1),
    }


def cloud_summary(m):
    fields = [[f.name, f.offset, f.datatype, f.count] for f in m.fields]
    pts = np.frombuffer(bytes(m.data), dtype="<f4").reshape(-1, m.point_step // 4)
    xyz = pts[:, :3]
    rgb = pts[:, 3].view("<u4") if len(pts) else np.zeros(0, dtype="<u4")
    return {
        "stamp_ns": stamp_ns(m.header), "frame_id": m.header.frame_id,
        "width": m.width, "height": m.height, "point_step": m.point_step,
        "row_step": m.row_step, "is_dense": bool(m.is_dense), "fields": fields,
        "points": len(pts),
        "min_m": xyz.min(axis=0).tolist() if len(pts) else [0.0] * 3,
        "max_m": xyz.max(axis=0).tolist() if len(pts) else [0.0] * 3,
        "finite": bool(np.isfinite(xyz).all()),
        "distinct_rgb": int(len(np.unique(rgb))),
    }


def tf_pairs(m):
    return sorted({(t.header.frame_id, t.child_frame_id) for t in m.transforms})


async def watch(url, seconds, want_channels, stall_at=None, stall_s=0.0, late_join=True):
    out = {"topics": {}, "odom": [], "maps": [], "clouds": [], "tf": [], "tf_static": [], "images": [],
           "depth": [], "slam_pose": [], "diagnostics": [], "fusion_health": None}
    # A stalling client gets a link of modest capacity: the kernel's receive buffer is not
    # allowed to grow to megabytes on loopback, so a client that stops reading backs up
    # into the server. (The others keep the kernel's buffers: a client that is only slow
    # for a moment on a loaded machine should not lose messages.)
    host, port = url.split("//", 1)[1].rsplit(":", 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if stall_at is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 64 * 1024)
    sock.connect((host, int(port)))
    async with websockets.connect(url, sock=sock, subprotocols=[SUBPROTOCOL],
                                  max_size=None) as ws:
        out["subprotocol"] = ws.subprotocol
        info, channels = await handshake(ws, want_channels)
        out["server_info"] = info
        out["channels"] = sorted(
            ({"topic": c["topic"], "encoding": c["encoding"], "schemaName": c["schemaName"],
              "schemaEncoding": c.get("schemaEncoding")} for c in channels.values()),
            key=lambda c: c["topic"])
        subs = {i + 1: c for i, c in enumerate(sorted(channels.values(), key=lambda c: c["id"]))}
        decoders = {sid: decoder_of(c) for sid, c in subs.items()}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": c["id"]} for sid, c in subs.items()]}))
        t_first = None
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                msg = await asyncio.wait_for(ws.recv(), max(0.01, end - time.monotonic()))
            except (asyncio.TimeoutError, websockets.ConnectionClosed):
                break  # the time is up, or the server is done (a replay's end)
            if isinstance(msg, str) or msg[0] != MESSAGE_DATA:
                continue
            sid, log_time = struct.unpack_from("<IQ", msg, 1)
            payload = msg[13:]
            topic = subs[sid]["topic"]
            t = out["topics"].setdefault(topic, {"count": 0, "bytes": 0, "first_log_ns": log_time})
            t["count"] += 1
            t["bytes"] += len(payload)
            t["last_log_ns"] = log_time
            t_first = t_first or time.monotonic()
            if stall_at is not None and "stall" not in out and time.monotonic() - t_first >= stall_at:
                t0 = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
                await asyncio.sleep(stall_s)  # nothing read: the socket backs up
                out["stall"] = [t0, time.clock_gettime_ns(time.CLOCK_MONOTONIC)]
            m = decoders[sid](payload)
            if topic == "/odom":
                p, q = m.pose.pose.position, m.pose.pose.orientation
                out["odom"].append([stamp_ns(m.header), log_time, m.header.frame_id,
                                    m.child_frame_id, p.x, p.y, p.z, q.x, q.y, q.z, q.w])
            elif topic == "/map":
                out["maps"].append(grid_summary(m))
            elif topic == "/slam/cloud":
                out["clouds"].append(cloud_summary(m))
            elif topic == "/tf":
                out["tf"] = sorted(set(map(tuple, out["tf"])) | set(tf_pairs(m)))
            elif topic == "/tf_static":
                out["tf_static"] = tf_pairs(m)
            elif topic == "/camera/color/image_raw/compressed":
                img = Image.open(io.BytesIO(bytes(m.data)))
                img.load()
                out["images"].append({"stamp_ns": stamp_ns(m.header), "format": m.format,
                                      "size": list(img.size), "mode": img.mode,
                                      "distinct": sum(1 for n in img.convert("L").histogram() if n)})
            elif topic == "/camera/depth":
                out["depth"].append({"stamp_ns": stamp_ns(m.header), "width": m.width,
                                     "height": m.height, "encoding": m.encoding,
                                     "bytes": len(m.data)})
            elif topic == "/slam/pose":
                out["slam_pose"].append(stamp_ns(m.header))
            elif topic == "/diagnostics":
                out["diagnostics"] += [s.name for s in m.status]
            elif topic == "/viwo/fusion_health":
                out["fusion_health"] = m
        out["watched_s"] = time.monotonic() - (t_first or time.monotonic())
    if not late_join:
        return out
    # A late joiner: the latched channels are sent again to a new subscriber.
    late = {"maps": [], "clouds": [], "tf_static": []}
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        _, channels = await handshake(ws, want_channels)
        by_topic = {c["topic"]: c for c in channels.values()}
        subs = {1: by_topic["/map"], 2: by_topic["/tf_static"], 3: by_topic["/slam/cloud"]}
        decoders = {sid: decoder_of(c) for sid, c in subs.items()}
        t0 = time.monotonic()
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": c["id"]} for sid, c in subs.items()]}))
        while time.monotonic() - t0 < 3 and not (late["maps"] and late["tf_static"]
                                                 and late["clouds"]):
            try:
                msg = await asyncio.wait_for(ws.recv(), 0.5)
            except asyncio.TimeoutError:
                continue
            if isinstance(msg, str) or msg[0] != MESSAGE_DATA:
                continue
            sid, _ = struct.unpack_from("<IQ", msg, 1)
            m = decoders[sid](msg[13:])
            if sid == 1:
                late["maps"].append(grid_summary(m))
            elif sid == 3:
                late["clouds"].append(cloud_summary(m))
            else:
                late["tf_static"] = tf_pairs(m)
        late["after_s"] = time.monotonic() - t0
    out["late"] = late
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("out")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--channels", type=int, default=11)
    ap.add_argument("--stall-at", type=float)
    ap.add_argument("--stall-s", type=float, default=10.0)
    ap.add_argument("--no-late", action="store_true")
    a = ap.parse_args()
    out = asyncio.run(watch(a.url, a.seconds, a.channels, a.stall_at, a.stall_s, not a.no_late))
    with open(a.out, "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    main()
