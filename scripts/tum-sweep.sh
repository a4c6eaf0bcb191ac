#!/usr/bin/env bash
# The camera-only SLAM on TUM fr1_rpy's visible 8 s under 15 conditions instead of one run:
# five start offsets (0, 7, 14, 21, 28 frames dropped) × every 1st, 2nd and 3rd frame (30,
# 15, 10 Hz: the faster-motion proxy), plus fr1_plant_19. Single runs on real frames move
# by tens of millimetres when a few frames change; the mean and worst over the conditions
# are what a front-end change is judged by.
#
#   scripts/tum-sweep.sh [SLAM.toml]      (from the repo root; release build of `viwo`)
#   VIWO_SWEEP_ROWS=1 scripts/tum-sweep.sh   also prints every run's row
#
# Data: ../shared/datasets/tum_rgbd (or $VIWO_TUM_DIR).
set -euo pipefail
cd "$(dirname "$0")/.."
data=${VIWO_TUM_DIR:-../shared/datasets/tum_rgbd}
[ -d "$data/fr1_rpy_first8s" ] || { echo "tum-sweep: no $data/fr1_rpy_first8s" >&2; exit 1; }
cargo build --release --locked -q -p viwo
viwo=target/release/viwo
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cfg=()
[ $# -ge 1 ] && cfg=(--config "$1")
src=$(cd "$data/fr1_rpy_first8s" && pwd)
rows="$work/rows"
: > "$rows"
for off in 0 7 14 21 28; do
  d="$work/rpy_$off"
  mkdir -p "$d"
  ln -s "$src/rgb" "$d/rgb"
  ln -s "$src/depth" "$d/depth"
  cp "$src/groundtruth.txt" "$d/"
  for f in rgb depth; do
    { grep '^#' "$src/$f.txt" || true; grep -v '^#' "$src/$f.txt" | tail -n +$((off + 1)); } > "$d/$f.txt"
  done
  for step in 1 2 3; do
    out=$("$viwo" eval slam --dataset "$d" --camera tum-fr1 --mode vo --out "$work/est.tum" -q --step "$step" "${cfg[@]}" 2> >(grep -v '^viwo: SLAM' >&2))
    ape=$(echo "$out" | grep -E '^  slam' | grep -oE 'rmse [0-9.]+' | cut -d' ' -f2)
    tracked=$(echo "$out" | grep -oE 'tracked [0-9]+ \([0-9.]+' | grep -oE '[0-9.]+$')
    ms=$(echo "$out" | grep -oE 'SLAM [0-9.]+ ms' | cut -d' ' -f2)
    echo "$off $step $ape $tracked $ms" >> "$rows"
  done
done
out=$("$viwo" eval slam --dataset "$data/fr1_plant_19" --camera tum-fr1 --mode vo --out "$work/est.tum" -q "${cfg[@]}" 2> >(grep -v '^viwo: SLAM' >&2))
plant_ape=$(echo "$out" | grep -E '^  slam' | grep -oE 'rmse [0-9.]+' | cut -d' ' -f2)
plant_tracked=$(echo "$out" | grep -oE 'tracked [0-9]+ \([0-9.]+' | grep -oE '[0-9.]+$')
echo "| fr1_rpy 8 s | runs | APE mean / median / worst (m) | tracked mean / worst (%) | SLAM ms/frame mean |"
echo "|---|---|---|---|---|"
for step in 1 2 3; do
  median=$(awk -v s="$step" '$2 == s { print $3 }' "$rows" | sort -g | awk '{ a[NR] = $1 } END { print a[int((NR + 1) / 2)] }')
  awk -v s="$step" -v med="$median" '$2 == s { n++; sum += $3; t += $4; ms += $5; if ($3 > mx) mx = $3; if (n == 1 || $4 < min) min = $4 }
    END { printf "| every %s. frame | %d | %.4f / %.4f / %.4f | %.1f / %.1f | %.2f |\n", s, n, sum / n, med, mx, t / n, min, ms / n }' "$rows"
done
echo
echo "fr1_plant_19: APE $plant_ape m, tracked $plant_tracked %"
if [ -n "${VIWO_SWEEP_ROWS:-}" ]; then
  echo
  echo "offset step ape_m tracked_% ms"
  cat "$rows"
fi
