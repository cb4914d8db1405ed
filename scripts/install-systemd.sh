#!/usr/bin/env bash
# Installs the release binaries into /usr/local/bin, the default configuration into
# /etc/chiron (kept if present) and the unit files into /etc/systemd/system, creates the system
# user and group `chiron` the units run as (idempotent: kept if present), then reloads systemd.
# Operators: `usermod -aG chiron USER` lets USER run chironctl against the daemon.
#
# `--users-only`: only create the user and group (CHIRON_USER, default chiron; the tests use a
# throw-away name), then exit.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

# The daemon and the HALs run as this user (see README "Users and permissions"); no login, no
# home. Idempotent: an existing user or group is kept as it is.
create_user() {
    local user="${CHIRON_USER:-chiron}"
    getent group "$user" >/dev/null || groupadd --system "$user"
    if ! getent passwd "$user" >/dev/null; then
        useradd --system --gid "$user" --no-create-home --home-dir /nonexistent \
            --shell /usr/sbin/nologin --comment "Chiron control daemon" "$user"
    fi
}
if [[ "${1:-}" == "--users-only" ]]; then
    create_user
    exit 0
fi
scripts/setup-deps.sh
cargo build --release --workspace --bins
for b in chirond chironctl chiron-dummy-hal chiron-sim-hal chiron-can-hal chiron-virtual-drives; do
    [[ -x target/release/$b ]] && install -m 0755 "target/release/$b" /usr/local/bin/
done
# chiron-sim-hal finds libmujoco through an rpath into this checkout; install the library beside it.
if [[ -f .deps/mujoco/lib/libmujoco.so.3.17.0 ]]; then
    install -d /usr/local/lib/chiron && cp -a .deps/mujoco/lib/libmujoco.so* /usr/local/lib/chiron/
fi
create_user
install -d /etc/chiron
[[ -f /etc/chiron/chirond.yaml ]] || install -m 0644 config/chirond/chirond.yaml /etc/chiron/chirond.yaml
install -m 0644 config/systemd/*.service config/systemd/*.target /etc/systemd/system/
# Group chiron may write /dev/cpu_dma_latency (the daemon's PM QoS request).
install -d /etc/udev/rules.d
install -m 0644 config/udev/90-chiron-cpu-dma-latency.rules /etc/udev/rules.d/
if [[ -e /dev/cpu_dma_latency ]] && getent group "${CHIRON_USER:-chiron}" >/dev/null; then
    udevadm trigger --action=change /dev/cpu_dma_latency 2>/dev/null ||
        { chgrp "${CHIRON_USER:-chiron}" /dev/cpu_dma_latency && chmod 0660 /dev/cpu_dma_latency; }
fi
# chironctl finds the daemon's control socket through this variable (login shells).
install -d /etc/profile.d
printf 'export CHIRON_CONTROL_SOCKET=/run/chiron/control.sock\n' >/etc/profile.d/chiron.sh
systemctl daemon-reload 2>/dev/null || echo "install-systemd: systemd is not running here; units installed, reload skipped"
