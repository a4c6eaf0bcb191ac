#!/usr/bin/env bash
# The HIL VM stage: boots Debian's stock kernel (which has vcan, can-raw and vivid as
# modules; the host kernel may have neither) in a small QEMU guest and runs, inside it,
# the STM32 CAN driver against the CAN simulator on vcan0, a candump capture, the V4L2
# driver on vivid, and viwod with [stm32] transport = "can" end to end. The guest prints
# `HIL-RESULT {json}` lines; this script adds the host-side DBC decode of the candump
# capture (cantools) and the stage's timings, and exits 0 when the guest ran every step.
# Whether the numbers are good is decided by hil-tests/tests/vm.rs, which calls this.
#
#   hil-tests/vm/run.sh                 # install what is missing, build, boot, run
#
# Environment:
#   VIWO_HIL_TIMEOUT   seconds QEMU may run before it is killed (default 420)
#   VIWO_HIL_KVM       auto (default: use KVM only if a probe boot succeeds), 0, 1
#   CARGO_TARGET_DIR   as for cargo (default target/); the guest build and the cached
#                      kernel/initramfs live under it
#
# Exit status: 0 the guest ran every step; 1 a step or the guest failed; 77 skipped
# (the line starting with HIL-SKIP says why: no root for apt, no QEMU, ...).
# See hil-tests/README.md and ../shared/notes/hil-vm.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$PWD
target=${CARGO_TARGET_DIR:-$root/target}
work=$target/hil-vm
mkdir -p "$work"
HIL_NAME=hil-vm
# shellcheck source=hil-tests/vm/lib.sh
. hil-tests/vm/lib.sh
stage_start=$(now)

# ---- 1. host packages --------------------------------------------------------------
t=$(now)
need_packages qemu-system-x86 linux-image-amd64 busybox-static kmod can-utils cpio xz-utils binutils
command -v qemu-system-x86_64 >/dev/null || skip "no qemu-system-x86_64 (package qemu-system-x86)"
t_install=$(since "$t")
pick_kernel

# ---- 2. guest binaries ---------------------------------------------------------------
# The host's own (glibc) builds, exactly as `cargo test --workspace` makes them (the
# test profile and the whole workspace's features): after the test step of
# scripts/test.sh this is a no-op, where a plain `cargo build` of the three binaries
# would rebuild everything with the dev profile's settings (≈ 4 min on 2 cores). Their
# few shared libraries go into the initramfs; debug info is stripped from the copies the
# guest gets. (`cargo test --no-run` also builds the bins and the examples.)
t=$(now)
bins=(viwod viwo viwo-hil-guest)
cargo test --locked --workspace --no-run
have_probe=0
if [ -x "$target/debug/examples/v4l2_probe" ]; then
    have_probe=1
else
    say "no v4l2_probe example was built: guest step 3 is skipped"
fi
for b in "${bins[@]}"; do
    [ -x "$target/debug/$b" ] || { echo "hil-vm: $target/debug/$b was not built" >&2; exit 1; }
done
bin_paths=()
for b in "${bins[@]}"; do bin_paths+=("$target/debug/$b"); done
[ "$have_probe" = 1 ] && bin_paths+=("$target/debug/examples/v4l2_probe")
t_build=$(since "$t")

# ---- 3. kernel and initramfs (cached per kernel version and init script) -----------
t=$(now)
modules=(virtio_ring virtio virtio_pci_modern_dev virtio_pci_legacy_dev virtio_pci
         netfs fscache 9pnet 9pnet_virtio 9p can can-raw can-dev vcan vivid)
# shared libraries of candump and the guest binaries (glibc, libgcc_s, the loader)
libs=$(ldd /usr/bin/candump "${bin_paths[@]}" | awk '{ for (i = 1; i <= NF; i++) if ($i ~ /^\// && $i !~ /:$/) print $i }' | sort -u)
key=$( (echo "$kver"; cat hil-tests/vm/init.sh; echo "${modules[*]}"; echo "$libs"; sha256sum /usr/bin/busybox /usr/bin/candump $libs) | sha256sum | cut -c1-16)
initrd=$work/initramfs-$key.cpio
if [ ! -s "$initrd" ]; then
    say "building the initramfs ($kver)"
    rm -rf "$work/root" && mkdir -p "$work/root"/{bin,lib/modules,lib64,lib/x86_64-linux-gnu,usr/bin}
    r=$work/root
    cp /usr/bin/busybox "$r/bin/busybox"
    ln -s busybox "$r/bin/sh"   # /init's interpreter
    cp hil-tests/vm/init.sh "$r/init" && chmod +x "$r/init"
    # modules in dependency order, each once
    initramfs_modules "$r" "${modules[@]}"
    # candump (glibc, dynamic) and the libraries it and the guest binaries link
    cp /usr/bin/candump "$r/usr/bin/"
    for lib in $libs; do
        mkdir -p "$r$(dirname "$lib")" && cp -L "$lib" "$r$lib"
    done
    pack_cpio "$r" "$initrd"
fi

# ---- 4. the share: binaries, configs, output ---------------------------------------
share=$work/share
rm -rf "$share" && mkdir -p "$share"/{bin,cfg,out}
for b in "${bin_paths[@]}"; do strip --strip-debug -o "$share/bin/$(basename "$b")" "$b"; done
cp hil-tests/vm/can.toml "$share/cfg/"
t_prepare=$(since "$t")

qemu_common=(-nographic -no-reboot -serial stdio -monitor none -m 1024 -smp 1 -nic none
    -kernel "$vmlinux" -initrd "$initrd"
    -virtfs "local,path=$share,mount_tag=host,security_model=none,id=host"
    -device isa-debug-exit,iobase=0xf4,iosize=4)
cmdline="console=ttyS0 panic=-1 loglevel=3"

# ---- 5. KVM only where a probe boot succeeds (a nested KVM hangs after SeaBIOS) -----
choose_accel "${qemu_common[@]}" -append "$cmdline probe=1"

# ---- 6. boot and run ---------------------------------------------------------------
boot_guest "${VIWO_HIL_TIMEOUT:-420}" "$work/console.log" "$cmdline rust_log=${VIWO_HIL_RUST_LOG:-warn}"

# ---- 7. host side: decode the guest's candump capture with the DBC (cantools) ------
py=$root/target/pyenv/bin/python
if ! "$py" -c 'import cantools' 2>/dev/null; then
    say "no cantools venv: running scripts/setup.sh"
    scripts/setup.sh >/dev/null
fi
if [ -s "$share/out/candump.log" ]; then
    "$py" hil-tests/vm/candump_dbc.py config/stm32.dbc "$share/out/candump.log" \
        "$share/out/candump-decoded.jsonl"
else
    echo 'HIL-RESULT {"step":"candump_dbc","error":"no candump capture from the guest"}'
fi

echo "HIL-RESULT {\"step\":\"timing\",\"accel\":\"${accel[1]}\",\"install_s\":$t_install,\"build_s\":$t_build,\"prepare_s\":$t_prepare,\"vm_s\":$t_vm,\"total_s\":$(since "$stage_start")}"
echo "HIL-OUT $share/out"
[ "$guest_ok" = 1 ] || exit 1
