#!/usr/bin/env bash
# The systemd HIL stage: boots Debian's stock kernel in QEMU with a Debian 12 root built
# from Debian's packages by mmdebstrap (systemd as PID 1, udev, sudo), installs viwod
# there with scripts/install.sh exactly as on a robot laptop, and runs the unit against
# the robot's hardware as the VM has it: the STM32 on vcan0 (`[stm32] transport =
# "can"`), a V4L2 camera on vivid, the Hi226 on a pty. The checks (vm/systemd-guest.sh)
# leave their output in the share's out/ directory; tests/vm_systemd.rs, which calls
# this, decides whether they passed.
#
#   hil-tests/vm/systemd.sh             # install what is missing, build, boot, run
#
# Environment: VIWO_HIL_TIMEOUT (seconds QEMU may run, default 600), VIWO_HIL_KVM and
# CARGO_TARGET_DIR as for vm/run.sh. The root image, kernel and initramfs are cached in
# $CARGO_TARGET_DIR/hil-vm/, keyed by the kernel, the package list and these scripts.
#
# Exit status: 0 the guest ran every check; 1 it did not; 77 skipped (HIL-SKIP says why).
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$PWD
target=${CARGO_TARGET_DIR:-$root/target}
work=$target/hil-vm
mkdir -p "$work"
HIL_NAME=hil-systemd
# shellcheck source=hil-tests/vm/lib.sh
. hil-tests/vm/lib.sh
stage_start=$(now)
[ "$(id -u)" = 0 ] || skip "building the guest's root image (mmdebstrap, mke2fs -d) needs root"

# ---- 1. host packages --------------------------------------------------------------
t=$(now)
need_packages qemu-system-x86 linux-image-amd64 busybox-static kmod cpio binutils mmdebstrap e2fsprogs
command -v qemu-system-x86_64 >/dev/null || skip "no qemu-system-x86_64 (package qemu-system-x86)"
t_install=$(since "$t")
pick_kernel

# ---- 2. the binaries: the test build, as for vm/run.sh ------------------------------
t=$(now)
cargo test --locked --workspace --no-run
bins=(viwod viwo viwo-hil-guest)
for b in "${bins[@]}"; do
    [ -x "$target/debug/$b" ] || { echo "hil-systemd: $target/debug/$b was not built" >&2; exit 1; }
done
t_build=$(since "$t")

# ---- 3. the Debian root image (cached) ---------------------------------------------
t=$(now)
packages=systemd,systemd-sysv,udev,sudo,iproute2,kmod
key=$( (echo "$kver $packages"; cat hil-tests/vm/systemd-root.sh hil-tests/vm/lib.sh) | sha256sum | cut -c1-16)
image=$work/systemd-root-$key.img
if [ ! -s "$image" ]; then
    say "building the Debian 12 root image (mmdebstrap: $packages)"
    tree=$work/systemd-root.tmp
    rm -rf "$tree" "$image.tmp"
    # The host's apt sources (Debian's mirror); no documentation, manuals or locales.
    mmdebstrap --quiet --variant=minbase --mode=root --format=directory \
        --include="$packages" --aptopt='Acquire::Languages "none"' \
        --dpkgopt='path-exclude=/usr/share/man/*' --dpkgopt='path-exclude=/usr/share/doc/*' \
        --dpkgopt='path-exclude=/usr/share/locale/*' \
        bookworm "$tree" > "$work/mmdebstrap.log" 2>&1 \
        || { tail -20 "$work/mmdebstrap.log"; skip "mmdebstrap could not build the Debian root (no mirror?)"; }
    bash hil-tests/vm/systemd-root.sh "$tree" "$kver"
    mke2fs -q -t ext4 -L viwo-root -d "$tree" "$image.tmp" 1536M
    rm -rf "$tree"
    mv "$image.tmp" "$image"
fi
t_image=$(since "$t")

# ---- 4. the initramfs that mounts it and starts systemd (cached) --------------------
initrd_modules=(virtio_pci virtio_blk ext4)
ikey=$( (echo "$kver ${initrd_modules[*]}"; cat hil-tests/vm/systemd-initrd.sh; sha256sum /usr/bin/busybox) | sha256sum | cut -c1-16)
initrd=$work/systemd-initramfs-$ikey.cpio
if [ ! -s "$initrd" ]; then
    r=$work/systemd-initrd.tmp
    rm -rf "$r" && mkdir -p "$r"/{bin,lib/modules}
    cp /usr/bin/busybox "$r/bin/busybox"
    ln -s busybox "$r/bin/sh"
    cp hil-tests/vm/systemd-initrd.sh "$r/init" && chmod +x "$r/init"
    initramfs_modules "$r" "${initrd_modules[@]}"
    pack_cpio "$r" "$initrd"
    rm -rf "$r"
fi

# ---- 5. the share: binaries, what install.sh installs, the checks, output ----------
share=$work/systemd-share
rm -rf "$share" && mkdir -p "$share"/{bin,cfg,out,repo/scripts,repo/config,repo/systemd}
for b in "${bins[@]}"; do strip --strip-debug -o "$share/bin/$b" "$target/debug/$b"; done
cp scripts/install.sh "$share/repo/scripts/"
cp config/viwod.toml "$share/repo/config/"
cp systemd/viwod.service systemd/99-viwo.rules "$share/repo/systemd/"
cp hil-tests/vm/systemd.toml "$share/cfg/"
cp hil-tests/vm/systemd-guest.sh "$share/guest.sh"
t_prepare=$(since "$t")

qemu_common=(-nographic -no-reboot -serial stdio -monitor none -m 1024 -smp 1 -nic none
    -kernel "$vmlinux" -initrd "$initrd"
    -drive "file=$image,if=virtio,format=raw,snapshot=on"
    -virtfs "local,path=$share,mount_tag=host,security_model=none,id=host"
    -device isa-debug-exit,iobase=0xf4,iosize=4)
cmdline="console=ttyS0 panic=-1 loglevel=3 systemd.show_status=0 rd.udev.log_level=3"

# ---- 6. accelerator, boot, checks --------------------------------------------------
choose_accel "${qemu_common[@]}" -append "$cmdline probe=1"
boot_guest "${VIWO_HIL_TIMEOUT:-600}" "$work/systemd-console.log" "$cmdline"
echo "HIL-RESULT {\"step\":\"timing\",\"accel\":\"${accel[1]}\",\"install_s\":$t_install,\"build_s\":$t_build,\"image_s\":$t_image,\"prepare_s\":$t_prepare,\"vm_s\":$t_vm,\"total_s\":$(since "$stage_start")}"
echo "HIL-OUT $share/out"
[ "$guest_ok" = 1 ] || exit 1
