#!/usr/bin/env bash
# Builds, lints and smoke-tests viwo-drivers' `realsense` feature (the D435 driver)
# against the librealsense2 C API inside the `pyrealsense2` wheel from PyPI.
#
# Debian 12 has no librealsense2 package, and CI cannot reach Intel's apt repository. The
# wheel ships no librealsense2.so and no headers, but its extension module exports the
# whole rs2_* C API; realsense-sys ships pre-generated bindings (its `buildtime-bindgen`
# feature stays off), so linking against that module is enough. This script:
#   1. installs the module's runtime needs (libpython3.11, libusb-1.0-0, libudev1) if missing;
#   2. pip-installs pyrealsense2 (pinned to the librealsense version realsense-sys 2.56.5
#      was generated from) into the repo's venv target/pyenv;
#   3. lays out target/rs2/: librealsense2.so -> a copy of the extension module that
#      also names libpython3.11 as a dependency (patchelf --add-needed: the module calls
#      into libpython without linking it, as Python extension modules do), and a
#      realsense2.pc (Version 2.x) whose Libs add `-Wl,--no-as-needed -lpython3.11` and an
#      rpath to target/rs2 for other consumers;
#   4. runs `cargo clippy -D warnings` (the driver and viwod with the feature) and the
#      `realsense_smoke` test (which builds and links)
#      with PKG_CONFIG_PATH pointing there (and LD_LIBRARY_PATH for running the test).
#
# Why the library carries the libpython dependency itself: cargo does not forward a
# dependency's `-Wl,...` link arguments (realsense-sys's build script turns the .pc's
# -Wl flags into `rustc-link-arg`, which applies to realsense-sys's own targets only), so
# the .pc's --no-as-needed and rpath never reach the test's link, and rustc's default
# --as-needed drops -lpython3.11 as unreferenced.
# On the robot none of this is needed: with Intel's librealsense2-dev installed,
# pkg-config finds Intel's realsense2.pc and the same `--features realsense` build uses it
# (see drivers/README.md).
#
#   scripts/realsense-from-pip.sh            # build + clippy + smoke test
#   scripts/realsense-from-pip.sh --no-clippy
#
# Exit status 0 only if everything ran and passed. If a prerequisite cannot be had
# (PyPI or the Debian mirror unreachable) it says so and exits non-zero, unless
# VIWO_REALSENSE_OPTIONAL=1, in which case it prints "SKIPPED: <why>" and exits 0.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

clippy=1
[ "${1:-}" = "--no-clippy" ] && clippy=0

# Pinned: realsense-sys 2.56.5's bindings are generated from librealsense 2.56.5.
pyrealsense2_version=${PYREALSENSE2_VERSION:-2.56.5.9235}
venv=target/pyenv
rs2=$root/target/rs2

skip() {
    if [ "${VIWO_REALSENSE_OPTIONAL:-0}" = 1 ]; then
        echo "realsense-from-pip: SKIPPED: $*"
        exit 0
    fi
    echo "realsense-from-pip: FAILED: $*" >&2
    exit 1
}

as_root() {
    if [ "$(id -u)" = 0 ]; then "$@"; elif command -v sudo >/dev/null; then sudo "$@"; else
        echo "realsense-from-pip: need root (or sudo) to run: $*" >&2; return 1; fi
}

# 1. Runtime libraries of the extension module (Debian 12's python3 is 3.11).
need=()
for p in libpython3.11 libusb-1.0-0 libudev1 python3-venv pkg-config patchelf binutils; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep "install ok installed" >/dev/null || need+=("$p")
done
if [ "${#need[@]}" -gt 0 ]; then
    echo "realsense-from-pip: installing Debian packages: ${need[*]}"
    as_root env DEBIAN_FRONTEND=noninteractive apt-get update -qq \
        || skip "apt-get update failed (Debian mirror unreachable?); needed: ${need[*]}"
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" \
        || skip "cannot install ${need[*]} with apt-get"
fi

# 2. pyrealsense2 in the repo's venv.
if [ ! -x "$venv/bin/python" ]; then
    mkdir -p target
    python3 -m venv "$venv" || skip "python3 -m venv $venv failed"
fi
py="$venv/bin/python"
"$py" -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version' 2>/dev/null \
    || skip "$venv is not a Python 3.11 venv ($("$py" -V 2>&1)); the wheel's module needs libpython3.11"
have=$("$py" -c 'import importlib.metadata as m; print(m.version("pyrealsense2"))' 2>/dev/null || true)
if [ "$have" != "$pyrealsense2_version" ]; then
    echo "realsense-from-pip: pip installing pyrealsense2==$pyrealsense2_version"
    "$py" -m pip install -q --disable-pip-version-check "pyrealsense2==$pyrealsense2_version" \
        || skip "pip could not install pyrealsense2==$pyrealsense2_version (PyPI unreachable?)"
fi
module=$("$py" - <<'EOF'
import glob, os, importlib.util
spec = importlib.util.find_spec("pyrealsense2")
d = os.path.dirname(spec.origin)
m = glob.glob(os.path.join(d, "pyrealsense2.cpython-311-*.so"))
print(m[0] if m else "")
EOF
)
[ -n "$module" ] && [ -f "$module" ] || skip "no pyrealsense2 extension module found in $venv"
# (grep without -q: an early exit would kill nm with SIGPIPE and fail the pipeline)
nm -D --defined-only "$module" | grep ' rs2_create_context$' >/dev/null \
    || skip "$module does not export the librealsense2 C API (rs2_create_context)"
# (awk reads to the end: exiting early would kill ldconfig with SIGPIPE and fail the pipeline)
libpython=$(ldconfig -p | awk '$1 == "libpython3.11.so.1.0" && !found { print $NF; found = 1 }')
[ -n "$libpython" ] || skip "libpython3.11.so.1.0 not found by ldconfig"
version=$("$py" -c 'import importlib.metadata as m; print(".".join(m.version("pyrealsense2").split(".")[:3]))')

# 3. target/rs2: the library under the names the linker and the loader look for, and its .pc.
mkdir -p "$rs2"
lib="librealsense2.so.${version%.*}"
sum=$(sha256sum "$module" | cut -d' ' -f1)
if [ "$(cat "$rs2/$lib.source" 2>/dev/null)" != "$sum" ]; then
    cp "$module" "$rs2/$lib.tmp"
    # two calls: patchelf 0.14 mixes up the strings when both edits are made in one
    patchelf --set-soname "$lib" "$rs2/$lib.tmp"
    patchelf --add-needed libpython3.11.so.1.0 "$rs2/$lib.tmp"
    [ "$(patchelf --print-soname "$rs2/$lib.tmp")" = "$lib" ] \
        && patchelf --print-needed "$rs2/$lib.tmp" | grep -x 'libpython3.11.so.1.0' >/dev/null \
        || skip "patchelf did not produce $lib with libpython3.11 as a dependency"
    mv "$rs2/$lib.tmp" "$rs2/$lib"
    echo "$sum" >"$rs2/$lib.source"
fi
ln -sfn "$lib" "$rs2/librealsense2.so"
# -lpython3.11 needs the unversioned name, which only libpython3.11-dev would install.
ln -sfn "$libpython" "$rs2/libpython3.11.so"
cat >"$rs2/realsense2.pc" <<EOF
# Generated by scripts/realsense-from-pip.sh: librealsense2's C API from the pyrealsense2
# wheel ($module), for CI builds only.
# (cargo ignores the -Wl flags of a dependency; $lib names libpython itself.)
prefix=$rs2
libdir=\${prefix}
includedir=\${prefix}/include

Name: realsense2
Description: librealsense2 C API from the pyrealsense2 $pyrealsense2_version wheel (viwo CI)
Version: $version
Libs: -L\${libdir} -lrealsense2 -Wl,--no-as-needed -lpython3.11 -Wl,-rpath,\${libdir}
Cflags: -I\${includedir}
EOF
echo "realsense-from-pip: librealsense2 $version from $module"

# 4. Build, lint, smoke-test.
export PKG_CONFIG_PATH="$rs2${PKG_CONFIG_PATH:+:$PKG_CONFIG_PATH}"
export PATH="$HOME/.cargo/bin:$PATH"
set -x
# (no separate `cargo build`: clippy checks the code and the smoke test builds and links it)
if [ "$clippy" = 1 ]; then
    cargo clippy --locked -p viwo-drivers -p viwod --features viwo-drivers/realsense,viwod/realsense --all-targets -- -D warnings
fi
LD_LIBRARY_PATH="$rs2${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" \
    cargo test --locked -p viwo-drivers --features realsense --test realsense_smoke -- --nocapture
