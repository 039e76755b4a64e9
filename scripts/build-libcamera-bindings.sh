#!/usr/bin/env bash
# Opt-in: build libcamera (with its virtual pipeline handler) and its Python bindings (`import libcamera`) for
# this project's .venv from a libcamera source tarball, e.g. the Raspberry Pi tree's
# libcamera-0.7.1+rpt20260429.tar.gz (a `git archive` of tag v0.7.1+rpt20260429).
#   bash scripts/build-libcamera-bindings.sh /path/to/libcamera-0.7.1+rpt20260429.tar.gz
#   make libcamera LIBCAMERA_SRC=/path/to/libcamera-0.7.1+rpt20260429.tar.gz
# What it does:
#   1. installs the Debian build packages that are missing (needs root only if some are);
#   2. makes a build-only venv ($PREFIX/build-venv, from .venv's Python 3.12) with pinned meson, ninja,
#      pybind11 (2.13.6: pybind11 3.x builds but its holders reject libcamera's Camera objects at run time)
#      and the code generators' modules (jinja2, ply, yaml);
#   3. configures with only the virtual pipeline handler, no IPA, no udev (the camera manager then enumerates
#      media devices through sysfs), no apps/tests/docs/gstreamer/v4l2 compat, offline (--wrap-mode=nodownload);
#   4. builds, installs into $PREFIX (default .libcamera/ in the repo, gitignored; the Python extension has an
#      rpath to its libraries),
#      and points .venv at the Python module with a .pth file.
# Cached: a stamp keyed on the tarball's sha256 and this script's sha256; a second run takes seconds.
# About 4 minutes on 2 shared cores for the first run.
# Environment: VENV (.venv), PREFIX (.libcamera), JOBS (ninja jobs, default: nproc).
set -euo pipefail

SRC_TARBALL=${1:-${LIBCAMERA_SRC:-}}
[[ -n "$SRC_TARBALL" ]] || {
  echo "usage: $0 LIBCAMERA_SOURCE.tar.gz  (or: make libcamera LIBCAMERA_SRC=LIBCAMERA_SOURCE.tar.gz)" >&2; exit 2; }
[[ -f "$SRC_TARBALL" ]] || { echo "libcamera source tarball not found: $SRC_TARBALL" >&2; exit 2; }
SRC_TARBALL=$(realpath "$SRC_TARBALL")
SCRIPT=$(realpath "$0")
cd "$(dirname "$SCRIPT")/.."

VENV=${VENV:-.venv}
PY="$VENV/bin/python"
PREFIX=$(realpath -m "${PREFIX:-.libcamera}")
JOBS=${JOBS:-$(nproc)}
STAMP="$PREFIX/.build-stamp"
APT_BUILD_PACKAGES=(g++ pkg-config libyuv-dev libjpeg-dev libyaml-dev libgnutls28-dev)
BUILD_PINS=(meson==1.12.1 ninja==1.13.2 pybind11==2.13.6 Jinja2==3.1.6 MarkupSafe==3.0.4 ply==3.11 PyYAML==6.0.4)

[[ -x "$PY" ]] || { echo "no $PY: run 'make setup' first" >&2; exit 2; }
want=$( (sha256sum "$SRC_TARBALL" | cut -d' ' -f1; sha256sum "$SCRIPT" | cut -d' ' -f1) | sha256sum | cut -d' ' -f1)

link_venv() {  # point the venv at the installed module (a .pth file) and check that it imports
  local mod site
  mod=$(find "$PREFIX/lib" -path '*/site-packages/libcamera/__init__.py' -print -quit)
  [[ -n "$mod" ]] || { echo "no libcamera Python module under $PREFIX/lib" >&2; return 1; }
  site=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
  dirname "$(dirname "$mod")" > "$site/libcamera-bindings.pth"
  "$PY" -c 'import libcamera, sys; print("libcamera bindings:", libcamera.__file__, file=sys.stderr)'
}

if [[ -f "$STAMP" && "$(cat "$STAMP")" == "$want" ]]; then
  link_venv && { echo "libcamera: up to date in $PREFIX (stamp matches)"; exit 0; }
fi

# 1. Debian build packages.
missing=()
for p in "${APT_BUILD_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  [[ $(id -u) -eq 0 ]] || { echo "missing Debian packages (run as root, or install them): ${missing[*]}" >&2; exit 1; }
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# 2. Build-only venv with pinned tools (the project venv gets nothing but the .pth file).
rm -rf "$PREFIX"
mkdir -p "$PREFIX"
BASEPY=$("$PY" -c 'import sys; print(sys._base_executable)')
"$BASEPY" -m venv "$PREFIX/build-venv"
"$PREFIX/build-venv/bin/python" -m pip install -q --disable-pip-version-check "${BUILD_PINS[@]}"
export PATH="$PREFIX/build-venv/bin:$PATH"  # meson's `python3` (module checks, the extension's ABI) and pybind11-config

# 3. Source and configuration.
mkdir -p "$PREFIX/src"
tar -xzf "$SRC_TARBALL" -C "$PREFIX/src" --strip-components=1
# The version libcamera reports: from the archive's folder (libcamera-0.7.1+rpt20260429 -> 0.7.1+rpt20260429),
# not from `git describe`, which would describe this repository (the source lies inside it).
top=$(tar -tzf "$SRC_TARBALL" | sed -n "1s|/.*||p")
if [[ ! -f "$PREFIX/src/.tarball-version" && "$top" == libcamera-[0-9]* ]]; then
  echo "${top#libcamera-}" > "$PREFIX/src/.tarball-version"
fi
# An rpath on the Python extension only: libcamera treats a libcamera.so with an rpath as "not installed"
# (and then searches the build tree for IPA modules and configuration files).
sed -i "s|cpp_args : pycamera_args)|cpp_args : pycamera_args, install_rpath : get_option('prefix') / get_option('libdir'))|" \
  "$PREFIX/src/src/py/libcamera/meson.build"
BUILD="$PREFIX/build"
meson setup "$BUILD" "$PREFIX/src" --prefix="$PREFIX" --libdir=lib --buildtype=release --wrap-mode=nodownload \
  -Dpipelines=virtual -Dipas= -Dudev=disabled -Dpycamera=enabled -Dv4l2=disabled -Dgstreamer=disabled \
  -Dcam=disabled -Dqcam=disabled -Dlc-compliance=disabled -Dtest=false -Ddocumentation=disabled \
  -Dtracing=disabled -Dandroid=disabled -Drpi-awb-nn=disabled -Dsoftisp-gpu=disabled -Dlibdw=disabled \
  -Dlibunwind=disabled -Dapps-output-dng=disabled -Dwerror=false >"$PREFIX/meson-setup.log" 2>&1 \
  || { tail -n 30 "$PREFIX/meson-setup.log" >&2; echo "meson setup failed (log: $PREFIX/meson-setup.log)" >&2; exit 1; }

# 4. Build, install, link the venv, stamp.
ninja -C "$BUILD" -j "$JOBS" >"$PREFIX/ninja.log" 2>&1 \
  || { tail -n 30 "$PREFIX/ninja.log" >&2; echo "build failed (log: $PREFIX/ninja.log)" >&2; exit 1; }
meson install -C "$BUILD" --quiet >"$PREFIX/install.log" 2>&1 \
  || { tail -n 30 "$PREFIX/install.log" >&2; echo "install failed" >&2; exit 1; }
rm -rf "$BUILD" "$PREFIX/src"
link_venv
echo "$want" > "$STAMP"
echo "libcamera: built and installed into $PREFIX"
