#!/usr/bin/env python3
"""Read a viwo field log with the Python MCAP tools the ROS/Foxglove world uses.

Decodes every message of every channel: CDR with `mcap-ros2-support` (from the ros2msg
schemas stored in the file), the JSON channels (bus topics without a ROS 2 message,
`/viwo/<topic>`) with the json module; a message that does not decode fails the run.
Prints one JSON object on stdout:

  {"topics": {"/imu": {"count": N, "schema": "sensor_msgs/msg/Imu"}, ...},
   "imu": [[stamp_ns, gx, gy, gz, ax, ay, az], ...],       # every /imu message
   "images": {topic: {"format": ..., "kinds": {"jpeg 640x480 3ch": N, ...}}}}

where "images" checks every sensor_msgs/CompressedImage on its own: a JPEG must run
from SOI to EOI with a baseline/progressive frame header, a compressedDepth PNG must
follow its 12-byte config header with a PNG signature and IHDR; the kind says what the
header declares (codec, size, channels or bit depth).

so a test can compare counts and values with what the daemon published.
Usage: python3 scripts/check_mcap.py FILE.mcap
Needs: pip install mcap mcap-ros2-support
"""

import json
import sys


def image_kind(data: bytes) -> str:
    """What a compressed image's own headers declare, or why it is not an image."""
    import struct

    png_sig = b"\x89PNG\r\n\x1a\n"
    if data[:2] == b"\xff\xd8":
        if data[-2:] != b"\xff\xd9":
            return "jpeg without EOI"
        i = 2
        while i + 4 <= len(data):
            if data[i] != 0xFF:
                return "jpeg with broken segments"
            marker = data[i + 1]
            (length,) = struct.unpack(">H", data[i + 2 : i + 4])
            if marker in (0xC0, 0xC1, 0xC2):
                h, w, nc = struct.unpack(">HHB", data[i + 5 : i + 10])
                return f"jpeg {w}x{h} {nc}ch"
            i += 2 + length
        return "jpeg without frame header"
    for off in (12, 0):  # compressedDepth puts a 12-byte config header first
        if data[off : off + 8] == png_sig and data[off + 12 : off + 16] == b"IHDR":
            w, h, depth, color = struct.unpack(">IIBB", data[off + 16 : off + 26])
            return f"png {w}x{h} {depth}bit color{color} at {off}"
    return "not jpeg or png"


def main() -> int:
    try:
        from mcap.reader import make_reader
        from mcap.decoder import DecoderFactory as McapDecoderFactory
        from mcap_ros2.decoder import DecoderFactory
    except ImportError as e:  # pragma: no cover - setup problem
        print(f"check_mcap: {e}; pip install mcap mcap-ros2-support", file=sys.stderr)
        return 2
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    class JsonDecoderFactory(McapDecoderFactory):
        def decoder_for(self, message_encoding, schema):
            if message_encoding != "json" or schema is None or schema.encoding != "jsonschema":
                return None
            return lambda data: json.loads(bytes(data))

    topics = {}
    imu = []
    images = {}
    with open(sys.argv[1], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            t = topics.setdefault(channel.topic, {"count": 0, "schema": schema.name})
            t["count"] += 1
            if channel.message_encoding == "json":
                t["fields"] = sorted(decoded)
            if channel.topic == "/imu":
                s = decoded.header.stamp
                g = decoded.angular_velocity
                a = decoded.linear_acceleration
                imu.append([s.sec * 1_000_000_000 + s.nanosec, g.x, g.y, g.z, a.x, a.y, a.z])
            if schema.name == "sensor_msgs/msg/CompressedImage":
                im = images.setdefault(channel.topic, {"format": decoded.format, "kinds": {}})
                kind = image_kind(bytes(decoded.data))
                im["kinds"][kind] = im["kinds"].get(kind, 0) + 1
    json.dump({"topics": topics, "imu": imu, "images": images}, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
