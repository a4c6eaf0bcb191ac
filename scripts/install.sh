#!/usr/bin/env bash
# Installs viwod as a systemd service on the robot laptop:
#   binaries            → $PREFIX/bin (default /usr/local/bin)
#   config              → /etc/viwo/viwod.toml (kept if it exists; checked with viwo check-config)
#   unit, udev rules    → /etc/systemd/system/viwod.service, /etc/udev/rules.d/99-viwo.rules
#   user                → viwo (system user, groups dialout video plugdev)
#   sudoers rule        → /etc/sudoers.d/viwo: members of group viwo run the viwo tools as
#                         user viwo (the service's bus is that user's; cli/src/access.rs)
# Usage: sudo scripts/install.sh [--no-build] [--no-start]
# DESTDIR=DIR installs into a staging root (packaging, tests) and skips user and systemctl;
# BIN_DIR=DIR takes the binaries from DIR instead of target/release (with --no-build).
set -euo pipefail
cd "$(dirname "$0")/.."
PREFIX=${PREFIX:-/usr/local}
DESTDIR=${DESTDIR:-}
BIN_DIR=${BIN_DIR:-target/release}
build=1; start=1
for a in "$@"; do
    case "$a" in
        --no-build) build=0 ;;
        --no-start) start=0 ;;
        *) echo "install: unknown option $a" >&2; exit 2 ;;
    esac
done
if [ "$build" = 1 ]; then
    cargo build --release --locked -p viwod -p viwo
fi
for b in viwod viwo; do
    [ -x "$BIN_DIR/$b" ] || { echo "install: $BIN_DIR/$b missing (build first)" >&2; exit 1; }
done
install -d "$DESTDIR$PREFIX/bin" "$DESTDIR/etc/viwo" "$DESTDIR/etc/systemd/system" "$DESTDIR/etc/udev/rules.d"
install -m 0755 "$BIN_DIR/viwod" "$BIN_DIR/viwo" "$DESTDIR$PREFIX/bin/"
if [ -e "$DESTDIR/etc/viwo/viwod.toml" ]; then
    echo "install: keeping existing /etc/viwo/viwod.toml"
else
    install -m 0644 config/viwod.toml "$DESTDIR/etc/viwo/viwod.toml"
fi
"$DESTDIR$PREFIX/bin/viwo" check-config "$DESTDIR/etc/viwo/viwod.toml"
sed "s|/usr/local/bin/viwod|$PREFIX/bin/viwod|" systemd/viwod.service > "$DESTDIR/etc/systemd/system/viwod.service"
chmod 0644 "$DESTDIR/etc/systemd/system/viwod.service"
install -m 0644 systemd/99-viwo.rules "$DESTDIR/etc/udev/rules.d/99-viwo.rules"
# iceoryx2 0.10 shares a bus between processes of one uid only: members of group viwo
# reach the service's bus by running the tools as user viwo (the viwo binary does that by
# itself through `sudo -n`), exactly this binary and nothing else.
[ -d "$DESTDIR/etc/sudoers.d" ] || install -d -m 0755 "$DESTDIR/etc/sudoers.d"
sudoers=$DESTDIR/etc/sudoers.d/viwo
{
    echo "# scripts/install.sh: members of group viwo run the viwo tools as user viwo, the"
    echo "# owner of viwod's bus in /run/viwo/iceoryx2 (systemd/README.md)."
    echo "%viwo ALL=(viwo) NOPASSWD: $PREFIX/bin/viwo"
} > "$sudoers.tmp"
chmod 0440 "$sudoers.tmp"
if command -v visudo >/dev/null && ! visudo -cqf "$sudoers.tmp"; then
    rm -f "$sudoers.tmp"
    echo "install: visudo rejects the sudoers rule for group viwo" >&2
    exit 1
fi
mv "$sudoers.tmp" "$sudoers"
[ -n "$DESTDIR" ] && { echo "install: staged into $DESTDIR"; exit 0; }

if ! id viwo >/dev/null 2>&1; then
    useradd --system --no-create-home --home-dir /var/lib/viwo --shell /usr/sbin/nologin viwo
fi
# The unit's SupplementaryGroups must all exist, or systemd refuses to start it.
for g in dialout video plugdev; do
    getent group "$g" >/dev/null || groupadd --system "$g"
    usermod -aG "$g" viwo
done
command -v sudo >/dev/null || echo "install: sudo is not installed: only root and user viwo can use the viwo tools on the service's bus (apt install sudo)"
udevadm control --reload-rules && udevadm trigger || echo "install: udev not running; rules apply at next boot"
systemctl daemon-reload
if [ "$start" = 1 ]; then
    systemctl enable --now viwod
    systemctl --no-pager status viwod || true
else
    systemctl enable viwod
fi
echo "install: done. Logs: journalctl -u viwod -f   Status: viwo status"
