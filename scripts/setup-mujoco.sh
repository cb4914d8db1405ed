#!/usr/bin/env bash
# Fetches the MuJoCo 3.17.0 shared library and C headers that `chiron-sim-hal` links against
# (through mujoco-rs =7.0.0) into <repo>/.deps/mujoco (git-ignored):
#
#   .deps/mujoco/lib-from-scripts-setup-mujoco.sh/libmujoco.so.3.17.0
#   .deps/mujoco/lib-from-scripts-setup-mujoco.sh/libmujoco.so -> libmujoco.so.3.17.0   (the name mujoco-rs looks for)
#   .deps/mujoco/include/mujoco/*.h
#
# The library folder's odd name is deliberate: when it is missing, the first build error comes
# from mujoco-rs's build script, which prints only the folder it looked in, so the name itself
# tells the reader what to run.
#
# The source is the PyPI wheel `mujoco==3.17.0`, fetched with `pip download --no-deps` (a full
# `pip install` would pull ~187 MB of Python packages the project does not need) and unpacked
# with Python's zipfile. Idempotent: when the library is already in place it returns at once.
# `.cargo/config.toml` points MUJOCO_DYNAMIC_LINK_DIR at that folder and sim-hal's build.rs
# adds an rpath, so nothing else (LD_LIBRARY_PATH, pkg-config) is needed.
#
# Usage: scripts/setup-mujoco.sh            (from anywhere)
#        MUJOCO_WHEEL=/path/to/mujoco-3.17.0-*.whl scripts/setup-mujoco.sh   (offline: use a local wheel)
set -euo pipefail

VERSION="3.17.0"
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DEST="$ROOT/.deps/mujoco"
LIBDIR_NAME="lib-from-scripts-setup-mujoco.sh"
LIB="$DEST/$LIBDIR_NAME/libmujoco.so.$VERSION"

fail() {
    echo "setup-mujoco: ERROR: $*" >&2
    exit 1
}

if [[ -f "$LIB" && -L "$DEST/$LIBDIR_NAME/libmujoco.so" && -f "$DEST/include/mujoco/mujoco.h" ]]; then
    echo "setup-mujoco: MuJoCo $VERSION already present in $DEST/$LIBDIR_NAME"
    exit 0
fi

PYTHON="${PYTHON:-$(command -v python3 || command -v python || true)}"
[[ -n "$PYTHON" ]] || fail "python3 not found: it is needed to run pip and to unpack the mujoco==$VERSION wheel"

TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

if [[ -n "${MUJOCO_WHEEL:-}" ]]; then
    [[ -f "$MUJOCO_WHEEL" ]] || fail "MUJOCO_WHEEL=$MUJOCO_WHEEL does not exist"
    WHEEL="$MUJOCO_WHEEL"
else
    echo "setup-mujoco: downloading the PyPI wheel mujoco==$VERSION (about 27 MB, no dependencies)"
    if ! "$PYTHON" -m pip --version >/dev/null 2>&1; then
        fail "pip is not available for $PYTHON (install python3-pip), so the wheel mujoco==$VERSION cannot be downloaded"
    fi
    if ! "$PYTHON" -m pip download --quiet --no-deps --only-binary=:all: "mujoco==$VERSION" -d "$TMP" >"$TMP/pip.log" 2>&1; then
        cat "$TMP/pip.log" >&2
        fail "'pip download --no-deps mujoco==$VERSION' failed (no network access to PyPI, or no wheel for this Python/platform; a Linux x86_64 or aarch64 wheel is needed). Set MUJOCO_WHEEL=<path to a mujoco-$VERSION wheel> to use a local copy."
    fi
    WHEEL="$(ls "$TMP"/mujoco-"$VERSION"-*.whl 2>/dev/null | head -n1 || true)"
    [[ -n "$WHEEL" ]] || fail "pip reported success but no mujoco-$VERSION wheel is in $TMP"
fi

echo "setup-mujoco: unpacking $(basename "$WHEEL") into $DEST"
rm -rf "$DEST.partial"
mkdir -p "$DEST.partial/$LIBDIR_NAME" "$DEST.partial/include"
if ! "$PYTHON" - "$WHEEL" "$DEST.partial" "$VERSION" "$LIBDIR_NAME" <<'EOF'
import os, shutil, sys, zipfile

wheel, dest, version, libdir = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4]
libname = f"mujoco/libmujoco.so.{version}"
with zipfile.ZipFile(wheel) as z:
    names = z.namelist()
    if libname not in names:
        sys.exit(f"{wheel} holds no {libname}")
    with z.open(libname) as src, open(os.path.join(dest, libdir, os.path.basename(libname)), "wb") as out:
        shutil.copyfileobj(src, out)
    headers = [n for n in names if n.startswith("mujoco/include/mujoco/") and n.endswith(".h")]
    if not any(n.endswith("/mujoco.h") for n in headers):
        sys.exit(f"{wheel} holds no mujoco/include/mujoco/mujoco.h")
    for n in headers:
        target = os.path.join(dest, "include", n[len("mujoco/include/"):])
        os.makedirs(os.path.dirname(target), exist_ok=True)
        with z.open(n) as src, open(target, "wb") as out:
            shutil.copyfileobj(src, out)
EOF
then
    rm -rf "$DEST.partial"
    fail "could not unpack libmujoco.so.$VERSION and the headers from $WHEEL"
fi
chmod 0755 "$DEST.partial/$LIBDIR_NAME/libmujoco.so.$VERSION"
ln -sf "libmujoco.so.$VERSION" "$DEST.partial/$LIBDIR_NAME/libmujoco.so"
ln -sf "libmujoco.so.$VERSION" "$DEST.partial/$LIBDIR_NAME/libmujoco.so.${VERSION%%.*}"
rm -rf "$DEST"
mv "$DEST.partial" "$DEST"
echo "setup-mujoco: MuJoCo $VERSION installed in $DEST/$LIBDIR_NAME (MUJOCO_DYNAMIC_LINK_DIR is set by .cargo/config.toml)"
