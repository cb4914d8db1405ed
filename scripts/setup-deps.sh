#!/usr/bin/env bash
# Installs what Chiron needs beyond the Rust toolchain, idempotently:
#   * Debian packages: systemd (for `systemd-analyze verify` in the tests), python3-pip
#     (to fetch the MuJoCo wheel), fonts-dejavu-core (text in the experiment plots' PNGs),
#     stress-ng (the machine load of scripts/soak) — only when missing, only as root;
#   * the MuJoCo 3.17.0 library (scripts/setup-mujoco.sh);
#   * a Python venv .deps/pyvenv with `mcap` and `websockets` (the monitor tests' readers);
#   * a Python venv at .deps/venv with the independent test clients' packages from PyPI
#     (eclipse-zenoh, pinned to the zenoh minor chiron-bridge uses, and rosbags).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

need=()
command -v systemd-analyze >/dev/null 2>&1 || need+=(systemd)
command -v strace >/dev/null 2>&1 || need+=(strace)
command -v stress-ng >/dev/null 2>&1 || need+=(stress-ng)
python3 -m pip --version >/dev/null 2>&1 || need+=(python3-pip)
python3 -c 'import ensurepip, venv' >/dev/null 2>&1 || need+=(python3-venv)
[[ -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ]] || need+=(fonts-dejavu-core)
if ((${#need[@]})); then
    if [[ $(id -u) -eq 0 ]] && command -v apt-get >/dev/null 2>&1; then
        echo "setup-deps: installing Debian packages: ${need[*]}"
        apt-get update -qq >/dev/null
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
    else
        echo "setup-deps: ERROR: missing ${need[*]}; install them (apt-get install ${need[*]}) or run as root" >&2
        exit 1
    fi
fi
"$ROOT/scripts/setup-mujoco.sh"

# Independent readers for the MCAP / Foxglove tests (tests/tests/monitor.rs): the official
# `mcap` Python library and `websockets`, in a venv under .deps/ (the tests fail, naming this
# script, when it is missing).
VENV="$ROOT/.deps/pyvenv"
if ! "$VENV/bin/python" -c "import mcap, websockets" >/dev/null 2>&1; then
    echo "setup-deps: creating $VENV with mcap and websockets"
    python3 -m venv "$VENV"
    "$VENV/bin/python" -m pip install -q --disable-pip-version-check mcap websockets
fi

# --- Python venv for the bridge's independent ROS 2 client (tests/tests/bridge.rs) ---
# eclipse-zenoh is pinned to the zenoh minor version of chiron-bridge's `zenoh` crate (1.6.x,
# the one rmw_zenoh jazzy 0.2.9 vendors): no cross-minor 1.x compatibility is promised.
VENV="$ROOT/.deps/venv"
PY_PKGS=(eclipse-zenoh==1.6.2 rosbags==0.11.9)
if ! "$VENV/bin/python" -c '
import sys, importlib.metadata as m
want = dict(a.split("==") for a in sys.argv[1:])
sys.exit(any(m.version(p) != v for p, v in want.items()))' "${PY_PKGS[@]}" >/dev/null 2>&1; then
    echo "setup-deps: creating $VENV with ${PY_PKGS[*]}"
    python3 -m venv "$VENV" || { echo "setup-deps: ERROR: cannot create the venv $VENV" >&2; exit 1; }
    "$VENV/bin/python" -m pip install -q "${PY_PKGS[@]}" ||
        { echo "setup-deps: ERROR: pip install ${PY_PKGS[*]} failed (PyPI unreachable?)" >&2; exit 1; }
fi
