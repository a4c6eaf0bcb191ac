#!/usr/bin/env bash
# Turns the mmdebstrap tree ROOT (Debian 12 minbase + systemd, udev, sudo, iproute2,
# kmod) into the systemd HIL guest's root (vm/systemd.sh runs it on the host, once per
# cache key): the kernel modules the checks need, a unit that runs the checks from the
# host share, a quiet console.
#   hil-tests/vm/systemd-root.sh ROOT KVER
set -euo pipefail
root=$1
kver=$2
here=$(cd "$(dirname "$0")" && pwd)
# shellcheck source=hil-tests/vm/lib.sh
. "$here/lib.sh"

# Modules: CAN, vivid and the 9p share, with their dependencies, where modprobe finds
# them (the initramfs loads virtio and ext4 before this root is mounted).
dest=$root/lib/modules/$kver
mkdir -p "$dest"
module_files vcan can-raw vivid 9p 9pnet_virtio | while read -r ko; do
    rel=${ko#/lib/modules/$kver/}
    rel=${rel#/usr/lib/modules/$kver/}
    mkdir -p "$dest/$(dirname "$rel")"
    cp "$ko" "$dest/$rel"
done
for f in modules.order modules.builtin modules.builtin.modinfo; do
    [ -f "/lib/modules/$kver/$f" ] && cp "/lib/modules/$kver/$f" "$dest/"
done
depmod -b "$root" "$kver"

echo viwo-hil > "$root/etc/hostname"
printf '127.0.0.1 localhost\n127.0.1.1 viwo-hil\n' > "$root/etc/hosts"
echo '/dev/vda / ext4 rw,noatime 0 0' > "$root/etc/fstab"

# The checks: vm/systemd-guest.sh from the host share, output on the serial console.
cat > "$root/etc/systemd/system/viwo-hil.service" <<'UNIT'
[Unit]
Description=viwo HIL checks (hil-tests/vm/systemd-guest.sh from the host's 9p share)
After=multi-user.target
[Service]
Type=oneshot
ExecStart=/bin/sh -c 'modprobe 9pnet_virtio && modprobe 9p && mkdir -p /mnt/hil && mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144 host /mnt/hil && exec /bin/bash /mnt/hil/guest.sh'
StandardOutput=tty
StandardError=tty
TTYPath=/dev/ttyS0
[Install]
WantedBy=multi-user.target
UNIT
mkdir -p "$root/etc/systemd/system/multi-user.target.wants"
ln -sf /etc/systemd/system/viwo-hil.service "$root/etc/systemd/system/multi-user.target.wants/viwo-hil.service"

# Nothing else on the console, no timers that start apt or scrubbers mid-check.
for u in serial-getty@ttyS0.service getty@tty1.service apt-daily.timer apt-daily-upgrade.timer \
         dpkg-db-backup.timer e2scrub_all.timer e2scrub_reap.service fstrim.timer \
         systemd-timesyncd.service; do
    ln -sf /dev/null "$root/etc/systemd/system/$u"
done
