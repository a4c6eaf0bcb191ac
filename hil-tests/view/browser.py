#!/usr/bin/env python3
"""The live view in headless Chromium (`hil-tests/tests/view.rs`).

Opens PAGE (hil-tests/view/browser/index.html with its bundle) in headless Chromium
with the daemon's WebSocket URL, drives it over the DevTools protocol until the page
has drawn the camera image and the occupancy grid on its canvases (title "drawn") or
TIMEOUT seconds pass, then saves a screenshot to PNG and what the page drew to JSON.

    browser.py PAGE_URL PNG JSON [--timeout S]
"""

import argparse
import asyncio
import base64
import json
import re
import shutil
import subprocess
import tempfile
import threading
import time
import urllib.request

import websockets


def chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return name
    raise SystemExit("no chromium on PATH")


async def drive(ws_url, png, out, timeout):
    async with websockets.connect(ws_url, max_size=None) as ws:
        n = 0

        async def call(method, **params):
            nonlocal n
            n += 1
            await ws.send(json.dumps({"id": n, "method": method, "params": params}))
            while True:
                r = json.loads(await ws.recv())
                if r.get("id") == n:
                    if "error" in r:
                        raise RuntimeError(f"{method}: {r['error']}")
                    return r["result"]

        expr = "document.title + '\\n' + document.getElementById('status').textContent"
        title, status = "", ""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            r = await call("Runtime.evaluate", expression=expr, returnByValue=True)
            value = r["result"].get("value")
            if value is None:  # the page is still loading
                await asyncio.sleep(0.2)
                continue
            title, status = value.split("\n", 1)
            if title == "drawn":
                break
            await asyncio.sleep(0.2)
        drawn_after = time.monotonic() - t0
        shot = await call("Page.captureScreenshot", format="png")
        with open(png, "wb") as f:
            f.write(base64.b64decode(shot["data"]))
        try:
            status = json.loads(status)
        except ValueError:
            pass
        with open(out, "w") as f:
            json.dump({"title": title, "status": status, "after_s": drawn_after}, f)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("page")
    ap.add_argument("png")
    ap.add_argument("json")
    ap.add_argument("--timeout", type=float, default=20.0)
    a = ap.parse_args()
    profile = tempfile.mkdtemp(prefix="viwo-chromium-")
    # --no-sandbox: the test runs as root in CI, where Chromium's sandbox refuses to start.
    p = subprocess.Popen(
        [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
         "--window-size=1200,560", "--remote-debugging-port=0", "--no-first-run",
         f"--user-data-dir={profile}", a.page],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        port = None
        for line in p.stderr:
            m = re.search(r"DevTools listening on ws://127\.0\.0\.1:(\d+)/", line)
            if m:
                port = int(m.group(1))
                break
        if port is None:
            raise SystemExit("chromium did not start its DevTools server")
        threading.Thread(target=lambda: [None for _ in p.stderr], daemon=True).start()
        pages = []
        for _ in range(50):
            pages = [t for t in json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json"))
                     if t.get("type") == "page"]
            if pages:
                break
            time.sleep(0.1)
        asyncio.run(drive(pages[0]["webSocketDebuggerUrl"], a.png, a.json, a.timeout))
    finally:
        p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
        shutil.rmtree(profile, ignore_errors=True)


if __name__ == "__main__":
    main()
