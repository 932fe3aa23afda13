#!/usr/bin/env bash
# Idempotent set-up of a Debian 12 machine for MIDA Paint development:
#   1. the shared libraries the bpy wheel (Blender 5.0 as a Python module) needs to
#      import and to render headless through EGL (Mesa llvmpipe without a GPU);
#   2. the project venv .venv (Python 3.11) with tools/requirements.txt.
# Each step is skipped when already done, so a second run is fast and needs no network.
# Environment: PYTHON (default python3.11) is the interpreter that creates .venv.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

PYTHON="${PYTHON:-python3.11}"
VENV="$root/.venv"
REQUIREMENTS="$root/tools/requirements.txt"
STAMP="$VENV/.requirements.sha256"

log() { echo "setup: $*" >&2; }

# -- 1. system libraries --------------------------------------------------------
# Found with `readelf -d` (NEEDED) on bpy/__init__.so and bpy/lib/*.so*, plus what a
# headless MIDA render dlopens (read from /proc/self/maps): libEGL.so.1, the Mesa EGL
# vendor libEGL_mesa.so.0 and the llvmpipe driver dri/swrast_dri.so. apt pulls in
# their own dependencies (libgbm1, libglapi-mesa, libllvm15, libxcb*, libwayland*, ...).
# libc6, libstdc++6 and libgcc-s1 are part of every Debian system. libcuda, libamdhip64
# and libze_loader are only wanted by the optional GPU denoiser devices.
APT_PACKAGES=(
  libegl1          # libEGL.so.1         (GLVND EGL loader, dlopened for the GPU context)
  libegl-mesa0     # libEGL_mesa.so.0    (Mesa EGL vendor, surfaceless platform)
  libgl1-mesa-dri  # dri/swrast_dri.so   (llvmpipe software rasterizer)
  libgl1           # libGL.so.1          (bpy/lib/libusd_ms.so)
  libglx-mesa0     # libGLX_mesa.so.0    (GLX vendor libGL.so.1 resolves to)
  libx11-6         # libX11.so.6         (bpy/__init__.so, bpy/lib)
  libxext6         # libXext.so.6
  libxfixes3       # libXfixes.so.3
  libxi6           # libXi.so.6          (bpy/__init__.so)
  libxrender1      # libXrender.so.1
  libxkbcommon0    # libxkbcommon.so.0   (bpy/__init__.so)
  libsm6           # libSM.so.6          (bpy/lib/libusd_ms.so)
  libice6          # libICE.so.6
  libxt6           # libXt.so.6          (bpy/lib/libMaterialXRenderHw.so.1)
  make             # the optional Makefile shortcuts
)

is_installed() {
  dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"
}

missing=()
if command -v dpkg-query >/dev/null 2>&1; then
  for pkg in "${APT_PACKAGES[@]}"; do
    is_installed "$pkg" || missing+=("$pkg")
  done
  # Debian's python3.11 makes venvs (ensurepip) only with python3.11-venv.
  if [ ! -x "$VENV/bin/python" ] && command -v "$PYTHON" >/dev/null 2>&1 &&
     ! "$PYTHON" -c "import ensurepip, venv" >/dev/null 2>&1; then
    missing+=("${PYTHON##*/}-venv")
  fi
else
  log "no dpkg: not a Debian system, make sure these are installed: ${APT_PACKAGES[*]}"
fi

if [ "${#missing[@]}" -gt 0 ]; then
  sudo=()
  if [ "$(id -u)" -ne 0 ]; then
    command -v sudo >/dev/null 2>&1 || { log "need root or sudo to install: ${missing[*]}"; exit 1; }
    sudo=(sudo)
  fi
  log "installing ${missing[*]}"
  "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive apt-get update -q
  "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${missing[@]}"
fi

# -- 2. Python venv ---------------------------------------------------------------
if [ ! -x "$VENV/bin/python" ]; then
  command -v "$PYTHON" >/dev/null 2>&1 || { log "$PYTHON not found (bpy 5.0 needs Python 3.11; set PYTHON=...)"; exit 1; }
  "$PYTHON" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' ||
    { log "$PYTHON is not Python 3.11 (bpy 5.0 needs 3.11; set PYTHON=...)"; exit 1; }
  log "creating $VENV"
  rm -f "$STAMP"
  "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' ||
  { log "$VENV is not a Python 3.11 venv: remove it and run again"; exit 1; }

want="$(sha256sum "$REQUIREMENTS" | cut -d' ' -f1)"
have="$(cat "$STAMP" 2>/dev/null || true)"
if [ "$want" != "$have" ]; then
  log "installing $(basename "$REQUIREMENTS") into $VENV"
  "$VENV/bin/python" -m pip install --disable-pip-version-check -q -r "$REQUIREMENTS"
  echo "$want" > "$STAMP"
fi

# -- 3. bundled wheels --------------------------------------------------------------
# The extension ships its readers as wheels (blender_manifest.toml lists wheels/*.whl);
# download the pinned pure-Python ones once. The manifest is checked against this list
# by tests/test_package.py.
WHEELS="$root/wheels"
WHEEL_LIST="$root/tools/wheels.txt"
want="$(sha256sum "$WHEEL_LIST" | cut -d' ' -f1)"
have="$(cat "$WHEELS/.wheels.sha256" 2>/dev/null || true)"
if [ "$want" != "$have" ]; then
  log "downloading the bundled wheels into $WHEELS"
  rm -rf "$WHEELS"
  mkdir -p "$WHEELS"
  "$VENV/bin/python" -m pip download --disable-pip-version-check -q --no-deps \
    --only-binary=:all: --python-version 3.11 -d "$WHEELS" -r "$WHEEL_LIST"
  echo "$want" > "$WHEELS/.wheels.sha256"
fi
log "ready ($VENV)"
