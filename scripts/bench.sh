#!/usr/bin/env bash
# Every benchmark in the repository, each beside its peer measured in the same run where
# one exists, into one table in BENCHMARKS.md (the part between the "bench.sh" markers),
# with the machine, the commit and the load; every benchmark's own output follows the
# table, and the raw outputs stay in target/bench/<UTC time>/.
#
#   benchmark                       peer in the same run
#   viwo decode hi226 (200 000 fr.) a C decoder printing the same JSON (benches/c)
#   bus zero_copy                   Vec + channel, Unix domain socket (copying IPC)
#   eval ape                        evo (Python API and the evo_ape command)
#   slam slam_vs_open3d             Open3D RGB-D odometry, simulated frames
#   slam tum_vs_open3d              Open3D RGB-D odometry, real TUM RGB-D frames
#   record recorder                 – (MB/s, CPU share per compression)
#   slam laps                       – (endurance of the closed loop, per lap)
#   criterion: core timesync_tf, firmware-protocol hi226_decode, fusion filter,
#              sim render, slam frontend   – (per-call cost)
#   scripts/latency.sh              – (end-to-end latency of viwod --sim per stage)
#
# Usage: scripts/bench.sh [--no-write] [--table target/bench/<time>]
#   --table DIR: no benchmark runs; the table again from a previous run's outputs in DIR
#   LAT_S=60   seconds per latency cell (default 30)      LAPS=3   laps (default 1)
#   CRIT="--warm-up-time 1 --measurement-time 3"          criterion settings
#   ONLY="decode zero_copy ..."                            a subset (names as in the table)
# Open3D and evo come from the project's venv (scripts/setup.sh makes target/pyenv, or
# set VIWO_PYTHON); without them their rows say so. Needs root for SCHED_FIFO parts.
# Nothing else should run on the machine meanwhile: the load is measured and printed.
set -euo pipefail
cd "$(dirname "$0")/.."
write=1
table_only=""
while [ $# -gt 0 ]; do
    case "$1" in
        --no-write) write=0 ;;
        --table) table_only=${2:?--table needs the directory of a previous run}; shift ;;
        *) echo "bench.sh: unknown argument $1" >&2; exit 2 ;;
    esac
    shift
done
lat_s=${LAT_S:-30}
laps=${LAPS:-1}
crit=${CRIT:---warm-up-time 1 --measurement-time 3}
only=${ONLY:-}
stamp=$(date -u +%Y%m%dT%H%M%SZ)
out=${table_only:-"target/bench/$stamp"}
mkdir -p "$out"
py=${VIWO_PYTHON:-target/pyenv/bin/python}
[ -x "$py" ] || py=python3
# the benches run in their crate's directory: an absolute path
py=$(command -v "$py" 2>/dev/null || echo "$py")
[[ "$py" == /* ]] || py="$PWD/$py"
export VIWO_PYTHON="$py"
# evo's command-line tools live next to its interpreter
export PATH="$(dirname "$py"):$PATH"
wanted() { [ -z "$only" ] || [[ " $only " == *" $1 "* ]]; }
load() { cut -d' ' -f1-3 /proc/loadavg; }

echo "bench.sh: outputs in $out"
[ -n "$table_only" ] || cargo build --release --locked -q -p viwo -p viwod
[ -n "$table_only" ] || {
    echo "commit=$(git rev-parse --short HEAD)$(git diff --quiet HEAD -- . ':!BENCHMARKS.md' || echo '+dirty')"
    echo "cpu=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//') × $(nproc)"
    echo "kernel=$(uname -r)"
    echo "rustc=$(rustc --version | cut -d' ' -f2)"
    echo "load_before=$(load)"
    echo "started=$(date -u '+%Y-%m-%d %H:%M UTC')"
} >"$out/machine"

# run NAME CMD...: the command's output into $out/NAME.txt, its wall time into NAME.secs
run() {
    local name=$1
    shift
    wanted "$name" || return 0
    [ -z "$table_only" ] || return 0
    echo "==> $name: $*"
    local t0 t1 rc=0
    t0=$(date +%s.%N)
    "$@" >"$out/$name.txt" 2>"$out/$name.err" || rc=$?
    t1=$(date +%s.%N)
    awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.0f\n", b - a }' >"$out/$name.secs"
    echo "$rc" >"$out/$name.rc"
    echo "    $(cat "$out/$name.secs") s, exit $rc, load $(load)"
}

# --- viwo decode hi226 against a C decoder printing the same lines -------------------
decode_bench() {
    local d="$out/decode" i
    mkdir -p "$d"
    cargo build --release --locked -q -p firmware-protocol --example hi226_capture
    target/release/examples/hi226_capture "$d/cap.bin" 200000 >/dev/null
    cc -O2 -o "$d/hi226_decode_c" firmware-protocol/benches/c/hi226_decode.c
    # alternating, 5 runs each, whole process, output to a file (as a user would)
    for i in 1 2 3 4 5; do
        /usr/bin/time -f "%e" -o "$d/c.$i" "$d/hi226_decode_c" "$d/cap.bin" >"$d/c.jsonl" 2>/dev/null
        /usr/bin/time -f "%e" -o "$d/v.$i" target/release/viwo decode hi226 "$d/cap.bin" >"$d/v.jsonl" 2>/dev/null
    done
    "$py" - "$d" <<'EOF'
import json, statistics, struct, sys
d = sys.argv[1]
INTS = {"frame", "offset", "payload_len", "temp_c", "time_ms"}
def f32(v, key=""):
    """Floats as the f32 they stand for (the C side prints %.9g, viwo the shortest form;
    a zero is 0 on one side, 0.0 on the other); the integer fields exactly."""
    if isinstance(v, dict):
        return {k: f32(x, k) for k, x in v.items()}
    if isinstance(v, list):
        return [f32(x, key) for x in v]
    if isinstance(v, (int, float)) and not isinstance(v, bool) and key not in INTS:
        return struct.unpack("f", struct.pack("f", float(v)))[0]
    return v
t = lambda k: sorted(float(open(f"{d}/{k}.{i}").read().split()[-1]) for i in range(1, 6))
c, v = t("c"), t("v")
n = bad = 0
with open(f"{d}/c.jsonl") as fc, open(f"{d}/v.jsonl") as fv:
    for a, b in zip(fc, fv):
        n += 1
        if f32(json.loads(a)) != f32(json.loads(b)):
            bad += 1
print(f"200000 frames: viwo decode hi226 median {statistics.median(v):.2f} s (best {v[0]:.2f}), "
      f"C decoder median {statistics.median(c):.2f} s (best {c[0]:.2f}); "
      f"viwo / C = {statistics.median(v) / statistics.median(c):.2f}× (median of 5 each, alternating)")
print(f"lines compared value for value: {n}, differing: {bad}")
EOF
    rm -f "$d/cap.bin" "$d/c.jsonl" "$d/v.jsonl"
}
run decode decode_bench

# --- the custom benches (each prints ours beside its peer) ---------------------------
run zero_copy cargo bench --locked -q -p viwo-bus --bench zero_copy
run ape cargo bench --locked -q -p viwo-eval --bench ape
run slam_vs_open3d cargo bench --locked -q -p viwo-slam --bench slam_vs_open3d
run tum_vs_open3d cargo bench --locked -q -p viwo-slam --bench tum_vs_open3d
run recorder cargo bench --locked -q -p viwo-record --bench recorder
run laps cargo bench --locked -q -p viwo-slam --bench laps -- --laps "$laps"

# --- criterion benches ----------------------------------------------------------------
crit_bench() {
    # shellcheck disable=SC2086
    cargo bench --locked -q -p "$1" --bench "$2" -- $crit
}
[ -n "$table_only" ] || touch "$out/.criterion-start"
run timesync_tf crit_bench viwo-core timesync_tf
run hi226_decode crit_bench firmware-protocol hi226_decode
run filter crit_bench viwo-fusion filter
run render crit_bench viwo-sim render
run frontend crit_bench viwo-slam frontend
[ -n "$table_only" ] || find target/criterion -path '*/new/estimates.json' -newer "$out/.criterion-start" 2>/dev/null |
    sort >"$out/criterion-files" || true

# --- end to end -------------------------------------------------------------------------
run latency scripts/latency.sh "$lat_s"

if [ -z "$table_only" ]; then
    echo "load_after=$(load)" >>"$out/machine"
    echo "ended=$(date -u '+%Y-%m-%d %H:%M UTC')" >>"$out/machine"
fi

# --- the table ----------------------------------------------------------------------------
"$py" - "$out" "$lat_s" "$laps" "$crit" >"$out/BENCH.md" <<'EOF'
import json, os, re, sys
out, lat_s, laps, crit = sys.argv[1:5]
m = dict(l.strip().split("=", 1) for l in open(f"{out}/machine") if "=" in l)
def text(name):
    p = f"{out}/{name}.txt"
    return open(p).read() if os.path.exists(p) else None
def secs(name):
    p = f"{out}/{name}.secs"
    return open(p).read().strip() if os.path.exists(p) else "–"
def rc(name):
    p = f"{out}/{name}.rc"
    return open(p).read().strip() if os.path.exists(p) else None
def grab(name, pattern, fmt):
    t = text(name)
    if t is None:
        return None
    found = re.findall(pattern, t, re.M)
    return fmt(found) if found else None
rows = []
def row(name, what, peer, headline, cmd):
    r = rc(name)
    if r is None:
        return
    if r != "0":
        headline = f"**failed (exit {r})**, see `{name}.err`"
    rows.append(f"| {name} | {what} | {peer} | {headline or 'see its output below'} | {secs(name)} | `{cmd}` |")
row("decode", "`viwo decode hi226` on 200 000 frames, whole process", "C decoder (`firmware-protocol/benches/c`), same JSON",
    grab("decode", r"^200000 frames: (.*)$", lambda f: f[0] + "; " + (grab("decode", r"^(lines compared.*)$", lambda g: g[0]) or "")),
    "ONLY=decode scripts/bench.sh")
row("zero_copy", "one 640×480 RGB-D frame, publish → receive", "Vec + channel, Unix socket",
    grab("zero_copy", r"p99 ratio copy / zero-copy: (.*)$", lambda f: "p99 copy / zero-copy: event-driven " + f[0] + (("; polling " + f[1]) if len(f) > 1 else "")),
    "cargo bench -p viwo-bus --bench zero_copy")
row("ape", "APE of 100 000 poses (read, associate, align, errors)", "evo",
    grab("ape", r"^(ape \d+ poses: .*)$", lambda f: f[0]), "cargo bench -p viwo-eval --bench ape")
row("slam_vs_open3d", "VO on 20 s of simulated RGB-D frames, APE and ms/frame", "Open3D RGB-D odometry",
    grab("slam_vs_open3d", r"^(speed-up .*)$", lambda f: f[0]), "cargo bench -p viwo-slam --bench slam_vs_open3d")
def tum(f):
    return "; ".join(f"{s} {meth.split(' (')[0]}: {ape} m, {ms} ms/frame" for s, meth, ape, ms in f)
row("tum_vs_open3d", "VO on real TUM RGB-D (Kinect) frames, APE and ms/frame", "Open3D RGB-D odometry",
    grab("tum_vs_open3d", r"^\| (\S+) \| ((?:viwo-slam vo|Open3D RGB-D odometry \(hybrid\))) \| \d+ \| [^|]+ \| ([^|]+) \| [^|]+ \| ([^|]+) \|$",
         lambda f: tum([(s, meth, a.strip(), ms.strip()) for s, meth, a, ms in f])),
    "cargo bench -p viwo-slam --bench tum_vs_open3d")
row("recorder", "field log writer: MB/s and CPU share at nominal rates", "–", None, "cargo bench -p viwo-record --bench recorder")
row("laps", f"closed loop SLAM ⇄ filter, {laps} lap(s) of the default room", "–", None, f"cargo bench -p viwo-slam --bench laps -- --laps {laps}")
crit_rows = []
files = open(f"{out}/criterion-files").read().splitlines() if os.path.exists(f"{out}/criterion-files") else []
for p in files:
    est = json.load(open(p))
    mean = est["mean"]["point_estimate"]
    ident = p.split("target/criterion/")[1].rsplit("/new/", 1)[0]
    unit = f"{mean / 1e6:.3f} ms" if mean >= 1e6 else (f"{mean / 1e3:.2f} µs" if mean >= 1e3 else f"{mean:.1f} ns")
    crit_rows.append((ident, unit))
for name, crate in [("timesync_tf", "viwo-core"), ("hi226_decode", "firmware-protocol"), ("filter", "viwo-fusion"), ("render", "viwo-sim"), ("frontend", "viwo-slam")]:
    row(name, "criterion, mean per iteration", "–", "in the criterion table below", f"cargo bench -p {crate} --bench {name}")
def lat(f):
    cells = []
    for l in f:
        c = [x.strip() for x in l.strip("|").split("|")]
        cells.append(f"SLAM {c[0]}, rt {c[1]}, {c[2]}: IMU {c[3]} µs, wheel {c[4]} µs")
    return "; ".join(cells)
row("latency", f"end to end, `viwod --sim`, {lat_s} s per cell (p50 / p99 / max)", "–",
    grab("latency", r"^(\| (?:on|off) \| (?:on|off)[^|]* \| .*)$", lat), f"scripts/latency.sh {lat_s}")
print("<!-- bench.sh: generated by scripts/bench.sh; do not edit by hand -->")
print(f"## All benchmarks, one run (`scripts/bench.sh`)\n")
print(f"Commit {m.get('commit')}, {m.get('cpu')}, kernel {m.get('kernel')}, rustc {m.get('rustc')}; "
      f"{m.get('started')} to {m.get('ended')}; load average (1, 5, 15 min) {m.get('load_before')} before, "
      f"{m.get('load_after')} after. Criterion settings `{crit}`. Each peer ran in the same run, "
      f"on the same input, right beside ours.\n")
print("| benchmark | what | peer | result | s | command |")
print("|---|---|---|---|---|---|")
for r in rows:
    print(r)
if crit_rows:
    print("\nCriterion, mean per iteration:\n")
    print("| benchmark id | mean |")
    print("|---|---|")
    for i, u in crit_rows:
        print(f"| {i} | {u} |")
print("\nEach benchmark's own output:\n")
for name in ["decode", "zero_copy", "ape", "slam_vs_open3d", "tum_vs_open3d", "recorder", "laps", "latency"]:
    t = text(name)
    if t is None:
        continue
    lines = [l for l in t.splitlines() if l.strip()]
    if name == "latency":
        lines = lines[-12:]
    print(f"<details><summary>{name}</summary>\n\n```\n" + "\n".join(lines[-60:]) + "\n```\n</details>\n")
print("<!-- bench.sh: end -->")
EOF

if [ "$write" = 1 ]; then
    "$py" - "$out/BENCH.md" BENCHMARKS.md <<'EOF'
import sys
new = open(sys.argv[1]).read().rstrip("\n") + "\n"
doc = open(sys.argv[2]).read()
a, b = "<!-- bench.sh: generated", "<!-- bench.sh: end -->"
if a in doc and b in doc:
    i, j = doc.index(a), doc.index(b) + len(b)
    doc = doc[:i] + new.rstrip("\n") + doc[j:]
else:
    doc = doc.rstrip("\n") + "\n\n" + new
open(sys.argv[2], "w").write(doc)
EOF
    echo "BENCHMARKS.md: table written ($out/BENCH.md)"
else
    cat "$out/BENCH.md"
fi
