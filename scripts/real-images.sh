#!/usr/bin/env bash
# Real photographs for training a loop-closure vocabulary, from Debian's own packages:
# the sample images of `opencv-doc` (examples/data: ~150 JPEG and PNG photographs and
# test charts). Nothing of the evaluation sequences (TUM RGB-D) is among them.
#
#   scripts/real-images.sh [OUT_DIR]     (default target/real-images)
#
# Then: cargo run --release -p viwo-slam --example train_vocabulary -- OUT.bin \
#         --images target/real-images
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-target/real-images}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
chmod 0755 "$work"
(cd "$work" && apt-get download opencv-doc >/dev/null)
dpkg-deb -x "$work"/opencv-doc_*.deb "$work/x"
mkdir -p "$out"
find "$work/x/usr/share/doc/opencv-doc/examples/data" -maxdepth 1 -type f \
    \( -iname '*.jpg' -o -iname '*.png' \) -exec cp {} "$out/" \;
echo "$(ls "$out" | wc -l) images in $out ($(dpkg-deb -f "$work"/opencv-doc_*.deb Package Version | tr '\n' ' '))"
