#!/usr/bin/env bash
# Installs the release binaries into /usr/local/bin, the default configuration into
# /etc/chiron (kept if present) and the unit files into /etc/systemd/system, then reloads systemd.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
scripts/setup-deps.sh
cargo build --release --workspace --bins
for b in chirond chironctl chiron-dummy-hal chiron-sim-hal chiron-can-hal chiron-virtual-drives; do
    [[ -x target/release/$b ]] && install -m 0755 "target/release/$b" /usr/local/bin/
done
# chiron-sim-hal finds libmujoco through an rpath into this checkout; install the library beside it.
if [[ -f .deps/mujoco/lib/libmujoco.so.3.17.0 ]]; then
    install -d /usr/local/lib/chiron && cp -a .deps/mujoco/lib/libmujoco.so* /usr/local/lib/chiron/
fi
install -d /etc/chiron
[[ -f /etc/chiron/chirond.yaml ]] || install -m 0644 config/chirond/chirond.yaml /etc/chiron/chirond.yaml
install -m 0644 config/systemd/*.service config/systemd/*.target /etc/systemd/system/
systemctl daemon-reload 2>/dev/null || echo "install-systemd: systemd is not running here; units installed, reload skipped"
