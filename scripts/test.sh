#!/usr/bin/env bash
# The whole test suite, exactly what CI runs (.ci/run calls this): installs what it
# needs, then format check, clippy -D warnings, the no_std builds, the tests (unit,
# conformance against the simulated devices, end-to-end daemon tests), the HIL VM stages
# (CAN and V4L2 in a QEMU guest; the systemd unit in a Debian guest) and the cross-checks against the tools the field trusts
# (cantools, evo, allantools, the Python MCAP readers).
set -euo pipefail
cd "$(dirname "$0")/.."
start=$(date +%s)
step() { echo; echo "==> $* ($(( $(date +%s) - start )) s)"; }

step "setup"
scripts/setup.sh
export PATH="$PWD/target/pyenv/bin:$HOME/.cargo/bin:$PATH"
# Cross-check tests fail (instead of skipping) when their Python tools are missing.
export VIWO_REQUIRE_CROSSCHECK=1
export CARGO_TERM_COLOR=never

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy -D warnings"
cargo clippy --workspace --all-targets --locked -- -D warnings

step "firmware-protocol no_std builds (host and thumbv7em-none-eabihf)"
cargo build --locked -p firmware-protocol --no-default-features
cargo build --locked -p firmware-protocol --no-default-features --target thumbv7em-none-eabihf

step "tests"
cargo test --workspace --locked

step "HIL VM stage: Debian kernel in QEMU with vcan and vivid (hil-tests/vm/run.sh)"
# --workspace: the same features as the test step, so nothing is rebuilt
VIWO_HIL_VM=require cargo test --locked --workspace --test vm -- --nocapture

step "HIL VM stage: viwod under systemd as PID 1, installed by install.sh (hil-tests/vm/systemd.sh)"
VIWO_HIL_VM=require cargo test --locked --workspace --test vm_systemd -- --nocapture

step "D435 driver against librealsense2 from the pyrealsense2 wheel"
scripts/realsense-from-pip.sh

step "DBC cross-check with cantools"
python3 scripts/check_dbc.py

echo
echo "all checks passed in $(( $(date +%s) - start )) s"
