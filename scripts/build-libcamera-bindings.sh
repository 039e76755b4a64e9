#!/usr/bin/env bash
# Opt-in: build libcamera's Python bindings (`import libcamera`) for this project's .venv from Debian 12's own
# libcamera source (0.0.3), with -Dpycamera=enabled. Debian ships no bindings, and `pip install rpi-libcamera`
# needs the network beyond the package registries. Takes about 4 minutes on 2 cores. Run as root:
#   sudo bash scripts/build-libcamera-bindings.sh        # then: .venv/bin/python -c 'import libcamera'
# What it does:
#   1. enables deb-src for the configured Debian mirrors (a copy of the deb entries) and fetches the source;
#   2. installs the build tools from Debian and pybind11 (which has smart_holder) from PyPI into the venv;
#   3. replaces libcamera's pybind11 subproject (a git wrap: it would clone) with the PyPI headers, binds
#      every class with py::classh (pybind11 3 has no "smart holder by default" switch) and removes an
#      unused `import imp` (the module is gone in Python 3.12);
#   4. configures against the venv's Python (its python3.pc), builds, installs into .venv/opt/libcamera
#      (with an rpath to its libraries) and points the venv at it with a .pth file.
# Environment: VENV (.venv), WORK (build folder, $VENV/src), JOBS (ninja jobs, 2).
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${VENV:-.venv}
PY="$VENV/bin/python"
WORK=$(realpath -m "${WORK:-$VENV/src}")
PREFIX=$(realpath -m "$VENV/opt/libcamera")
JOBS=${JOBS:-2}
PYBIND11_VERSION=3.1.0

[[ -x "$PY" ]] || { echo "no $PY: run 'make setup' first" >&2; exit 1; }
[[ $(id -u) -eq 0 ]] || { echo "run as root (it installs Debian packages)" >&2; exit 1; }
export DEBIAN_FRONTEND=noninteractive

# 1. Debian source of libcamera.
if ! apt-get source --print-uris libcamera >/dev/null 2>&1; then
  if [[ -f /etc/apt/sources.list.d/debian.sources ]]; then
    sed -n 's/^Types: deb$/Types: deb-src/; /^Types:\|^URIs:\|^Suites:\|^Components:\|^Signed-By:\|^$/p' \
      /etc/apt/sources.list.d/debian.sources > /etc/apt/sources.list.d/firerig-deb-src.sources
  else
    grep -h '^deb ' /etc/apt/sources.list | sed 's/^deb /deb-src /' > /etc/apt/sources.list.d/firerig-deb-src.list
  fi
  apt-get update -qq
fi
apt-get install -y -qq --no-install-recommends dpkg-dev meson ninja-build pkg-config g++ python3-yaml \
  python3-ply python3-jinja2 libyaml-dev libgnutls28-dev libudev-dev openssl >/dev/null
mkdir -p "$WORK"
(cd "$WORK" && rm -rf libcamera-*/ && apt-get source -qq libcamera)
SRC=$(find "$WORK" -maxdepth 1 -type d -name 'libcamera-*' | head -n1)
[[ -n "$SRC" ]] || { echo "apt-get source libcamera gave no source tree" >&2; exit 1; }

# 2. pybind11 headers from PyPI.
"$PY" -m pip install -q "pybind11==$PYBIND11_VERSION"
PYBIND11_INC=$("$PY" -c 'import pybind11; print(pybind11.get_include())')

# 3. Source fixes.
rm -rf "$SRC/subprojects/pybind11" "$SRC"/subprojects/pybind11*.wrap
mkdir -p "$SRC/subprojects/pybind11/shim/pybind11"
ln -s "$PYBIND11_INC" "$SRC/subprojects/pybind11/include"
# libcamera 0.0.3 includes <pybind11/smart_holder.h>; pybind11 3 merged it into the main headers.
printf '#pragma once\n#include <pybind11/pybind11.h>\n' > "$SRC/subprojects/pybind11/shim/pybind11/smart_holder.h"
cat > "$SRC/subprojects/pybind11/meson.build" <<EOF
project('pybind11', 'cpp', version : '$PYBIND11_VERSION')
pybind11_dep = declare_dependency(include_directories : include_directories('include', 'shim'))
EOF
sed -i 's/py::class_<\([^<>,]*\)>/py::classh<\1>/g' "$SRC"/src/py/libcamera/*.cpp
if grep -rn --include='*.py' '\bimp\.' "$SRC" >/dev/null; then
  echo "a script in $SRC uses the imp module: removing 'import imp' is not enough" >&2; exit 1
fi
grep -rl --include='*.py' '^import imp$' "$SRC" | xargs -r sed -i '/^import imp$/d'

# 4. Build against the venv's Python, install into a private prefix.
LIBPC=$("$PY" -c 'import sysconfig; print(sysconfig.get_config_var("LIBPC"))')
PYVER=$("$PY" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
BUILD="$WORK/build"
rm -rf "$BUILD"
PKG_CONFIG_PATH="$LIBPC" meson setup "$BUILD" "$SRC" --prefix="$PREFIX" --libdir=lib --buildtype=release \
  -Dwerror=false -Dpycamera=enabled -Dv4l2=false -Dgstreamer=disabled -Dcam=disabled -Dqcam=disabled \
  -Dlc-compliance=disabled -Dtest=false -Ddocumentation=disabled -Dtracing=disabled \
  -Dcpp_link_args="-Wl,-rpath,$PREFIX/lib"
ninja -C "$BUILD" -j "$JOBS"
meson install -C "$BUILD" --quiet
SITE=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
echo "$PREFIX/lib/python$PYVER/site-packages" > "$SITE/libcamera-bindings.pth"
"$PY" -c 'import libcamera; print("libcamera bindings:", libcamera.__file__)'
