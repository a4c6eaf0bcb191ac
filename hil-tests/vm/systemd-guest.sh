#!/bin/bash
# The checks of the systemd HIL stage, run as root by viwo-hil.service inside the guest
# (Debian 12 with systemd as PID 1, vm/systemd.sh). The share is /mnt/hil: bin/ (viwod,
# viwo, viwo-hil-guest), repo/ (scripts/install.sh and what it installs), cfg/, out/.
# Every check leaves its output in out/NAME.{out,err,rc,s} and, for the unit's state,
# out/NAME.show (`systemctl show viwod`); one `HIL-RESULT {json}` progress line per
# check goes to the console. The host test (tests/vm_systemd.rs) decides on the files.
# Leaves QEMU through isa-debug-exit: 0 when every check ran (not: passed).
set -u
share=/mnt/hil
out=$share/out
export PATH=/usr/local/bin:/usr/local/sbin:/usr/sbin:/usr/bin:/sbin:/bin
cd /

now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.2f", b - a }'; }
result() { echo "HIL-RESULT {\"step\":\"$1\",\"rc\":$2,\"s\":$3}"; }
leave() {
    sync
    echo "HIL-DONE status=$1 uptime_s=$(cut -d' ' -f1 /proc/uptime)"
    printf "\\$(printf '%03o' "$1")" | dd of=/dev/port bs=1 seek=244 count=1 2>/dev/null
    systemctl poweroff --force --force
}
# capture NAME CMD...: runs CMD, keeps stdout, stderr, exit status and duration.
capture() {
    local name=$1 t rc
    shift
    t=$(now)
    "$@" > "$out/$name.out" 2> "$out/$name.err"
    rc=$?
    echo "$rc" > "$out/$name.rc"
    since "$t" > "$out/$name.s"
    result "$name" "$rc" "$(cat "$out/$name.s")"
    return 0
}
show() {
    systemctl show viwod -p ActiveState -p SubState -p Result -p NRestarts -p MainPID \
        -p ExecMainStatus -p ExecMainCode -p StatusText -p WatchdogUSec > "$out/$1.show"
}
# wait_for SECONDS CMD...: until CMD succeeds, polling every 0.5 s.
wait_for() {
    local end=$(( $(date +%s) + $1 ))
    shift
    until "$@"; do
        [ "$(date +%s)" -ge "$end" ] && return 1
        sleep 0.5
    done
}
restarts() { systemctl show viwod -p NRestarts --value; }

echo "HIL-RESULT {\"step\":\"boot\",\"kernel\":\"$(uname -r)\",\"pid1\":\"$(cat /proc/1/comm)\",\"uptime_s\":$(cut -d' ' -f1 /proc/uptime)}"
systemd-analyze time > "$out/boot-time.out" 2>&1

# The robot's hardware as this VM has it: a CAN interface, a V4L2 camera.
capture modules sh -c 'modprobe vcan && modprobe can-raw && modprobe vivid && ip link add dev vcan0 type vcan && ip link set vcan0 up && udevadm settle && ls -l /dev/video0'

# The configuration first: install.sh keeps an existing one and checks it.
mkdir -p /etc/viwo
cp "$share/cfg/systemd.toml" /etc/viwo/viwod.toml
capture install env BIN_DIR="$share/bin" bash "$share/repo/scripts/install.sh" --no-build --no-start
install -m 0755 "$share/bin/viwo-hil-guest" /usr/local/bin/
useradd --create-home --groups viwo alice
useradd --create-home mallory

# The Hi226 and the STM32, in their own process like hardware: the IMU's pty gets the
# owner and mode udev gives a USB serial adapter (root:dialout 0660). The unit's
# DevicePolicy allows ttyUSB/ttyACM, not ptys: a drop-in adds them for this test only.
mkdir -p /run/hil
viwo-hil-guest devices --imu /run/hil/imu --can vcan0 > "$out/devices.out" 2> "$out/devices.err" &
wait_for 20 test -e /run/hil/imu
pty=$(readlink -f /run/hil/imu)
chgrp dialout "$pty" && chmod 0660 "$pty"
mkdir -p /etc/systemd/system/viwod.service.d
printf '[Service]\n# HIL only: the simulated Hi226 is on a pty\nDeviceAllow=char-pts rw\n' \
    > /etc/systemd/system/viwod.service.d/hil-pty.conf
systemctl daemon-reload

# 1. start: Type=notify returns once viwod said READY=1
capture start systemctl start viwod
show start
journalctl -u viwod -b --no-pager -o cat > "$out/start.journal" 2>&1
ls -la /run/viwo /run/viwo/iceoryx2 > "$out/rundir.out" 2>&1

# 2. the tools: a member (through sudo), root (drops to viwo), a non-member (refused)
sleep 3
capture alice_imu runuser -u alice -- viwo hz imu --duration 4
capture alice_wheel runuser -u alice -- viwo hz wheel --duration 4
capture alice_camera runuser -u alice -- viwo hz camera --duration 4
capture root_status viwo status --wait 2
capture mallory_imu runuser -u mallory -- viwo hz imu --duration 2
capture mallory_dir runuser -u mallory -- ls /run/viwo/iceoryx2
show running

# 3. a hung reader thread: the watchdog (WatchdogSec=10s) kills it, systemd restarts it
printf '[Service]\nExecStart=\nExecStart=/usr/local/bin/viwod --config /etc/viwo/viwod.toml --debug-hang imu:3\n' \
    > /etc/systemd/system/viwod.service.d/hil-hang.conf
systemctl daemon-reload
t=$(now)
systemctl restart viwod
# a manual (re)start resets NRestarts: from here it counts the automatic ones
before=$(restarts)
wait_for 60 sh -c '[ "$(systemctl show viwod -p NRestarts --value)" -ge 1 ]'
echo "$before $(restarts)" > "$out/watchdog.restarts"
since "$t" > "$out/watchdog.s"
rm /etc/systemd/system/viwod.service.d/hil-hang.conf
systemctl daemon-reload
journalctl -u viwod -b --no-pager > "$out/watchdog.journal" 2>&1
result watchdog 0 "$(cat "$out/watchdog.s")"
# right after the automatic restart: the instance it started (still with the hang) is
# being set up, and this restart kills it mid-start; the next start must still come up
capture restart systemctl restart viwod
journalctl -u viwod -b --no-pager -o cat > "$out/restart.journal" 2>&1
sleep 2
capture restarted_imu runuser -u alice -- viwo hz imu --duration 3
show restarted

# 4. a clean stop: SIGTERM, exit 0 within TimeoutStopSec, the field log finished
capture stop systemctl stop viwod
show stopped
journalctl -u viwod -b --no-pager -o cat > "$out/stop.journal" 2>&1
ls -l /var/log/viwo /var/lib/viwo > "$out/state.out" 2>&1
log=$(ls -t /var/log/viwo/*.mcap 2>/dev/null | grep -v camera | head -1)
capture log_info runuser -u viwo -- viwo log info "${log:-/var/log/viwo/none.mcap}"
[ -n "$log" ] && cp "$log" "$out/field.mcap"

# 5. a broken config: exit 2, no restart loop
cp /etc/viwo/viwod.toml /etc/viwo/viwod.toml.good
printf '[imu]\nport = "/run/hil/imu"\nbaud = "fast"\n' > /etc/viwo/viwod.toml
capture broken_start systemctl start viwod
sleep 8
show broken
journalctl -u viwod -b --no-pager -o cat -n 30 > "$out/broken.journal" 2>&1
cp /etc/viwo/viwod.toml.good /etc/viwo/viwod.toml

systemctl --no-pager status viwod > "$out/final-status.out" 2>&1
leave 0
