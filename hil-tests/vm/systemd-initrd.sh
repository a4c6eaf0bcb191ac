#!/bin/sh
# /init of the systemd HIL guest's initramfs (vm/systemd.sh): loads the virtio and ext4
# modules, mounts the Debian root image (/dev/vda) and hands over to systemd as PID 1.
# probe=1 on the kernel command line: only show that the guest boots (the KVM probe).
/bin/busybox mkdir -p /proc /sys /dev /newroot /usr/bin /usr/sbin /sbin
/bin/busybox --install -s
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
if [ "${probe:-0}" = 1 ]; then
    echo "HIL-PROBE-OK"
    printf '\000' | dd of=/dev/port bs=1 seek=244 count=1 2>/dev/null
    echo o > /proc/sysrq-trigger
fi
for m in $(cat /lib/modules/order); do
    insmod "/lib/modules/$m.ko" 2>/dev/null || echo "HIL-LOG insmod $m failed"
done
i=0
while [ ! -b /dev/vda ] && [ $i -lt 50 ]; do sleep 0.1; i=$((i + 1)); done
if ! mount -t ext4 -o rw,noatime /dev/vda /newroot; then
    echo 'HIL-RESULT {"step":"boot","error":"cannot mount the root image /dev/vda"}'
    printf '\001' | dd of=/dev/port bs=1 seek=244 count=1 2>/dev/null
    echo o > /proc/sysrq-trigger
fi
umount /proc /sys
mount --move /dev /newroot/dev
exec switch_root /newroot /sbin/init
