# Shared by the HIL VM runners (run.sh: busybox guest; systemd.sh: Debian with systemd
# as PID 1). Sourced, not run. Expects $work (the cache directory) and $HIL_NAME (the
# prefix of progress lines).

now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }
say() { echo "${HIL_NAME:-hil-vm}: $*"; }
skip() { echo "HIL-SKIP $*"; exit 77; }

as_root() {
    if [ "$(id -u)" = 0 ]; then "$@"
    elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then sudo "$@"
    else return 1; fi
}

# need_packages PKG...: installs the missing ones with apt (--no-install-recommends), or
# skips the stage (exit 77) when that is not possible.
need_packages() {
    local need=() p
    for p in "$@"; do
        dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep "install ok installed" >/dev/null || need+=("$p")
    done
    [ "${#need[@]}" -eq 0 ] && return 0
    say "installing ${need[*]} (apt, --no-install-recommends)"
    # INITRD=No: the host does not need an initrd for the guest's kernel (saves ~60 s).
    as_root env DEBIAN_FRONTEND=noninteractive apt-get update -qq \
        || skip "cannot run apt-get as root (no root, no passwordless sudo): need ${need[*]}"
    as_root env DEBIAN_FRONTEND=noninteractive INITRD=No apt-get install -y -qq \
        --no-install-recommends "${need[@]}" >/dev/null \
        || skip "apt-get install ${need[*]} failed"
}

# pick_kernel: sets $kver to the newest installed Debian kernel that ships vcan.ko, and
# $vmlinux to its plain ELF image in $work (extracted once: it boots ~5 s faster than
# the bzImage under emulation).
pick_kernel() {
    local m v
    kver=""
    for m in $(ls -d /lib/modules/*/ 2>/dev/null | sort -V); do
        v=$(basename "$m")
        [ -f "/boot/vmlinuz-$v" ] && [ -f "$m/kernel/drivers/net/can/vcan.ko" ] && kver=$v
    done
    [ -n "$kver" ] || skip "no /boot/vmlinuz-* with vcan.ko in /lib/modules (package linux-image-amd64)"
    vmlinux=$work/vmlinux-$kver
    if [ ! -s "$vmlinux" ]; then
        python3 hil-tests/vm/extract_vmlinux.py "/boot/vmlinuz-$kver" "$vmlinux.tmp" \
            && mv "$vmlinux.tmp" "$vmlinux" || { rm -f "$vmlinux.tmp"; cp "/boot/vmlinuz-$kver" "$vmlinux"; }
    fi
}

# module_files MODULE...: the .ko paths of the modules and their dependencies, in load
# order, each once.
module_files() {
    local m
    for m in "$@"; do
        modprobe -S "$kver" --show-depends "$m" | awk '$1 == "insmod" { print $2 }'
    done | awk '!seen[$0]++'
}

# initramfs_modules ROOT MODULE...: the modules and their dependencies as
# ROOT/lib/modules/NAME.ko, their load order in ROOT/lib/modules/order (the /init
# scripts insmod them in that order).
initramfs_modules() {
    local r=$1 ko name
    shift
    mkdir -p "$r/lib/modules"
    : > "$r/lib/modules/order"
    module_files "$@" | while read -r ko; do
        name=$(basename "$ko" .ko)
        cp "$ko" "$r/lib/modules/$name.ko"
        echo "$name" >> "$r/lib/modules/order"
    done
}

# pack_cpio ROOT OUT: ROOT as a newc cpio archive (an initramfs) at OUT, atomically.
pack_cpio() {
    (cd "$1" && find . | cpio -o -H newc --quiet) > "$2.tmp" && mv "$2.tmp" "$2"
}

# boot_guest TIMEOUT CONSOLE APPEND: boots QEMU with $accel and $qemu_common and the
# kernel command line APPEND under `timeout TIMEOUT`, the console teed to CONSOLE;
# sets $t_vm (s) and $guest_ok (1 when the guest left through isa-debug-exit with 0).
boot_guest() {
    local t qemu_status
    t=$(now)
    set +e
    timeout "$1" qemu-system-x86_64 "${accel[@]}" "${qemu_common[@]}" \
        -append "$3" </dev/null 2>&1 | tee "$2"
    qemu_status=${PIPESTATUS[0]}
    set -e
    t_vm=$(since "$t")
    guest_ok=0
    case $qemu_status in
        1) guest_ok=1 ;;                             # debug-exit 0: the guest ran every step
        124) say "QEMU killed after $1 s (guest hung?)" ;;
        *) say "QEMU exited with $qemu_status" ;;
    esac
}

# choose_accel QEMU-ARGS...: sets $accel to KVM only where a probe boot with these
# arguments prints HIL-PROBE-OK within 15 s (a nested KVM hangs after SeaBIOS; the
# answer is cached per kernel), else to TCG. VIWO_HIL_KVM=0 never tries, =1 always
# uses KVM.
choose_accel() {
    accel=(-accel tcg,thread=multi -cpu max)
    local kvm=${VIWO_HIL_KVM:-auto} probe_cache=$work/kvm-probe-$kver t
    if [ "$kvm" != 0 ] && [ -w /dev/kvm ]; then
        if [ ! -f "$probe_cache" ]; then
            t=$(now)
            if timeout 15 qemu-system-x86_64 -accel kvm -cpu host "$@" </dev/null 2>/dev/null \
                | grep HIL-PROBE-OK >/dev/null; then
                echo yes > "$probe_cache"
            else
                echo no > "$probe_cache"
            fi
            say "KVM probe boot: $(cat "$probe_cache") ($(since "$t") s)"
        fi
        if [ "$(cat "$probe_cache")" = yes ] || [ "$kvm" = 1 ]; then
            accel=(-accel kvm -cpu host)
        fi
    fi
    say "accelerator: ${accel[1]}"
}
