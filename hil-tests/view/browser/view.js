// The live view in a browser: connects to viwod's Foxglove WebSocket server with the
// Foxglove client library, decodes the JPEG colour image and the occupancy grid with
// Foxglove's ROS 2 deserializer, and draws both on canvases. The status line says what
// was drawn; hil-tests/tests/view.rs reads it and the screenshot.
import { FoxgloveClient } from "@foxglove/ws-protocol";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import { parse } from "@foxglove/rosmsg";

const url = new URLSearchParams(location.search).get("ws") ?? "ws://127.0.0.1:8765";
const status = document.getElementById("status");
const state = { image: null, map: null, error: null };
const show = () => {
  status.textContent = JSON.stringify(state);
  if (state.image && state.map) document.title = "drawn";
};

const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
const client = new FoxgloveClient({ ws });
const readers = new Map(); // subscription id -> [topic, reader]
client.on("error", (e) => { state.error = String(e); show(); });
client.on("advertise", (channels) => {
  for (const ch of channels) {
    if (ch.topic !== "/camera/color/image_raw/compressed" && ch.topic !== "/map") continue;
    const reader = new MessageReader(parse(ch.schema, { ros2: true }));
    readers.set(client.subscribe(ch.id), [ch.topic, reader]);
  }
});

function distinct(ctx, w, h) {
  const px = ctx.getImageData(0, 0, w, h).data;
  const seen = new Set();
  for (let i = 0; i < px.length && seen.size < 1000; i += 4 * 7) {
    seen.add((px[i] << 16) | (px[i + 1] << 8) | px[i + 2]);
  }
  return seen.size;
}

async function drawImage(m) {
  const blob = new Blob([m.data], { type: "image/jpeg" });
  const bmp = await createImageBitmap(blob);
  const c = document.getElementById("image");
  c.width = bmp.width;
  c.height = bmp.height;
  const ctx = c.getContext("2d");
  ctx.drawImage(bmp, 0, 0);
  state.image = { width: bmp.width, height: bmp.height, colours: distinct(ctx, c.width, c.height) };
}

function drawMap(m) {
  const { width, height } = m.info;
  const c = document.getElementById("map");
  c.width = width;
  c.height = height;
  const ctx = c.getContext("2d");
  const img = ctx.createImageData(width, height);
  let occupied = 0;
  for (let y = 0; y < height; y++) {
    for (let x = 0; x < width; x++) {
      const v = m.data[y * width + x];
      // row 0 of the grid is its bottom: draw it at the canvas bottom
      const o = ((height - 1 - y) * width + x) * 4;
      const g = v < 0 ? 128 : 255 - Math.round((v * 255) / 100);
      if (v === 100) occupied++;
      img.data[o] = img.data[o + 1] = img.data[o + 2] = g;
      img.data[o + 3] = 255;
    }
  }
  ctx.putImageData(img, 0, 0);
  state.map = { width, height, occupied, colours: distinct(ctx, width, height) };
}

client.on("message", ({ subscriptionId, data }) => {
  const r = readers.get(subscriptionId);
  if (!r) return;
  const [topic, reader] = r;
  const m = reader.readMessage(data);
  (topic === "/map" ? Promise.resolve(drawMap(m)) : drawImage(m))
    .then(show)
    .catch((e) => { state.error = String(e); show(); });
});
