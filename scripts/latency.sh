#!/usr/bin/env bash
# End-to-end latency of `viwod --sim`, stage by stage (`viwo latency`): IMU and encoder
# frames from the wire to the fused pose received in another process, camera frames to
# the filter's corrected pose. One run per cell of the matrix
#   SLAM and camera on / off (--no-camera)  ×  [realtime] off / on  ×  idle / loaded,
# DURATION seconds each (default 60). With [realtime] the measuring process runs at
# SCHED_FIFO 60 too (a consumer that matters on a robot is given a priority as well);
# without it, at the default policy. "loaded" is one busy loop per core beside the daemon
# at the default policy (LOAD=compile instead rebuilds a crate in a loop, as a parallel
# compile on the robot's laptop would). The field log records in every run (--log-dir),
# as on the robot. Also measured: the daemon's CPU over the window, as a share of one
# core, without the simulator's own threads (sim-* device threads and viwod-camera,
# which renders the simulated camera's frames; on a robot that thread reads the D435).
# Needs root for SCHED_FIFO and mlockall.
# Prints a table per run and a summary table (markdown) at the end.
# Cells name [realtime] as nort, rt, or rtq (rt with cpu_dma_latency_us = 0).
# Usage: scripts/latency.sh [DURATION_S]   (LOAD=busy|compile, CELLS="slam,rt,idle ...")
set -euo pipefail
cd "$(dirname "$0")/.."
dur=${1:-60}
load_kind=${LOAD:-busy}
cargo build --release --locked -q -p viwod -p viwo
tmp=$(mktemp -d)
loadpids=()
daemon=""
cleanup() {
    for p in "${loadpids[@]}"; do kill "$p" 2>/dev/null || true; done
    [ -n "$daemon" ] && kill "$daemon" 2>/dev/null || true
    rm -rf "$tmp"
}
trap cleanup EXIT
hz=$(getconf CLK_TCK)
# per-thread utime+stime (ticks) of process $1, by thread name
snap() {
    for t in /proc/"$1"/task/*; do
        name=$(cat "$t/comm" 2>/dev/null) || continue
        ticks=$(sed 's/.*) //' "$t/stat" 2>/dev/null | awk '{print $12 + $13}') || continue
        echo "$name $ticks"
    done | awk '{ s[$1] += $2 } END { for (n in s) print n, s[n] }'
}
printf '[realtime]\nenabled = true\n' >"$tmp/rt.toml"
printf '[realtime]\nenabled = false\n' >"$tmp/nort.toml"
# rtq: [realtime] with the CPU wake-up latency held at 0 µs (cpu_dma_latency_us)
printf '[realtime]\nenabled = true\ncpu_dma_latency_us = 0\n' >"$tmp/rtq.toml"

load_start() {
    case "$load_kind" in
        busy)
            for _ in $(seq "$(nproc)"); do
                (while :; do :; done) &
                loadpids+=($!)
            done
            ;;
        compile)
            (while :; do
                cargo build --release -q -p viwo-fusion --target-dir "$tmp/load-target" >/dev/null 2>&1 || true
                rm -rf "$tmp/load-target"
            done) &
            loadpids+=($!)
            ;;
        *) echo "LOAD must be busy or compile" >&2; exit 2 ;;
    esac
}
load_stop() {
    for p in "${loadpids[@]}"; do
        pkill -P "$p" 2>/dev/null || true
        kill "$p" 2>/dev/null || true
    done
    loadpids=()
}

cells=${CELLS:-"slam,nort,idle slam,rt,idle slam,nort,load slam,rt,load noslam,nort,idle noslam,rt,idle noslam,nort,load noslam,rt,load"}
summary="$tmp/summary.md"
echo "| SLAM | [realtime] | load | IMU wire → pose p50 / p99 / max µs | wheel wire → pose p50 / p99 / max µs | camera frame → corrected pose p50 / p99 / max ms | camera stamp → corrected pose p50 / p99 / max ms | visual poses / frames | viwod CPU, % of a core (simulator) | log MB/h |" >"$summary"
echo "|---|---|---|---|---|---|---|---|---|---|" >>"$summary"
i=0
for cell in $cells; do
    IFS=, read -r slam rt load <<<"$cell"
    i=$((i + 1))
    ns="latency-$$-$i"
    mkdir -p "$tmp/log-$i"
    args=(--sim --namespace "$ns" --duration $((dur + 20)) --log warn --config "$tmp/$rt.toml"
        --log-dir "$tmp/log-$i")
    [ "$slam" = noslam ] && args+=(--no-camera)
    [ "$load" = load ] && load_start
    target/release/viwod "${args[@]}" 2>"$tmp/viwod-$i.log" &
    daemon=$!
    # the filter initializes on a standstill, the SLAM makes its first keyframes
    sleep 8
    measure=(target/release/viwo --namespace "$ns" latency --duration "$dur" --json)
    [ "$rt" != nort ] && measure=(chrt -f 60 "${measure[@]}")
    echo "==> SLAM $slam, $rt, $load ($load_kind): ${dur} s"
    t0=$(snap "$daemon"); log0=$(du -sk "$tmp/log-$i" | cut -f1)
    "${measure[@]}" >"$tmp/run-$i.json"
    t1=$(snap "$daemon"); log1=$(du -sk "$tmp/log-$i" | cut -f1)
    cpu=$(join <(echo "$t0" | sort) <(echo "$t1" | sort) | awk -v hz="$hz" -v dur="$dur" '
        { pct = 100 * ($3 - $2) / hz / dur; if ($1 ~ /^sim-/ || $1 == "viwod-camera") sim += pct; else own += pct }
        END { printf "%.1f (%.1f)", own, sim }')
    mbh=$(awk -v a="$log0" -v b="$log1" -v d="$dur" 'BEGIN { printf "%.0f", (b - a) / 1024 * 3600 / d }')
    kill "$daemon" 2>/dev/null || true
    wait "$daemon" 2>/dev/null || true
    daemon=""
    load_stop
    python3 - "$tmp/run-$i.json" "$slam" "$rt" "$load" "$load_kind" "$cpu" "$mbh" >>"$summary" <<'EOF'
import json, sys
r = json.load(open(sys.argv[1]))
st = {s["stage"]: s for s in r["stages"]}
for s in r["stages"]:
    print(f"    {s['stage']:<48} n {s['n']:>6}  p50 {s['p50_us']:>9.0f}  p90 {s['p90_us']:>9.0f}  p99 {s['p99_us']:>9.0f}  max {s['max_us']:>9.0f} µs", file=sys.stderr)
def us(name):
    s = st[name]
    return f"{s['p50_us']:.0f} / {s['p99_us']:.0f} / {s['max_us']:.0f}" if s["n"] else "–"
def ms(name):
    s = st[name]
    return f"{s['p50_us']/1e3:.1f} / {s['p99_us']/1e3:.1f} / {s['max_us']/1e3:.1f}" if s["n"] else "–"
m = r["matched"]
load = sys.argv[4] if sys.argv[4] == "idle" else f"loaded ({sys.argv[5]})"
print(f"| {'on' if sys.argv[2] == 'slam' else 'off'} | {dict(rt='on', rtq='on, cpu_dma_latency 0').get(sys.argv[3], 'off')} | {load} | "
      f"{us('imu: wire → fused pose received')} | {us('wheel: wire → fused pose received')} | "
      f"{ms('camera: frame → corrected pose received')} | "
      f"{ms('camera: image stamp → corrected pose received')} | {m['frames_with_visual_pose']} / {m['frames']} | "
      f"{sys.argv[6]} | {sys.argv[7]} |")
EOF
done
echo
echo "$(nproc) cores, $(uname -r), commit $(git rev-parse --short HEAD), ${dur} s per run:"
cat "$summary"
