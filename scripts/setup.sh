#!/usr/bin/env bash
# One-shot, idempotent set-up for a Debian 12 machine: apt packages, Python 3.12, .venv, pinned packages.
# A second run checks a stamp and returns in well under a second.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(gir1.2-aravis-0.8 libaravis-0.8-0 aravis-tools libgirepository1.0-dev libcairo2-dev pkg-config iproute2 ffmpeg chromium)
VENV=.venv
STAMP="$VENV/.setup-stamp"
want=$(cat requirements.txt scripts/setup.sh pyproject.toml | sha256sum | cut -d' ' -f1)

# numba's kernels (recon/_kernels), compiled into their on-disk caches (recon/_kernels/__pycache__) so that
# no run waits for them; redone when a kernel module changes or the cache (with its stamp) is gone.
KSTAMP=recon/_kernels/__pycache__/.firerig-kernels-stamp
kernels_want() { cat recon/_kernels/*.py pipeline/precompile.py requirements.txt | sha256sum | cut -d' ' -f1; }
compile_kernels() {
  local k; k=$(kernels_want)
  if [[ -f "$KSTAMP" && "$(cat "$KSTAMP")" == "$k" ]]; then
    return 0
  fi
  echo "firerig setup: compiling the numba kernels (about a minute, once)"
  PYTHONPATH="$PWD" "$VENV/bin/python" -m pipeline.precompile
  mkdir -p "$(dirname "$KSTAMP")" && echo "$k" > "$KSTAMP"
}

if [[ -f "$STAMP" && "$(cat "$STAMP")" == "$want" ]]; then
  compile_kernels
  exit 0
fi

# 1. Debian packages (Aravis typelib and tools, PyGObject's build dependencies).
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  cmd="apt-get update && apt-get install -y --no-install-recommends ${missing[*]}"
  if [[ $(id -u) -ne 0 ]]; then
    echo "firerig setup: these Debian packages are missing: ${missing[*]}" >&2
    echo "Run as root, then run make again:" >&2
    echo "  sudo sh -c '$cmd'" >&2
    exit 1
  fi
  echo "firerig setup: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq && apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# 2. Python 3.12 or newer (mrcal's wheels are cp312/cp313): PATH first, then pyenv's versions.
find_python() {
  local c
  for c in python3.12 python3.13; do
    if command -v "$c" >/dev/null && "$c" -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null; then
      command -v "$c"; return
    fi
  done
  if command -v pyenv >/dev/null; then
    for c in "$(pyenv root)"/versions/3.12*/bin/python3.12 "$(pyenv root)"/versions/3.13*/bin/python3.13; do
      [[ -x "$c" ]] && { echo "$c"; return; }
    done
  fi
  for c in "$HOME"/.pyenv/versions/3.12*/bin/python3.12; do [[ -x "$c" ]] && { echo "$c"; return; }; done
  return 1
}
if [[ ! -x "$VENV/bin/python" ]]; then
  PY=$(find_python) || { echo "firerig setup: Python 3.12 or 3.13 not found (PATH or pyenv). Install it, then run make again." >&2; exit 1; }
  echo "firerig setup: creating $VENV with $PY"
  "$PY" -m venv "$VENV"
fi

# 3. Pinned packages. mrcal without its dependencies (its dependency pyfltk, the FLTK GUI bindings, cannot build here).
"$VENV/bin/python" -m pip install -q --upgrade "pip==26.3"
"$VENV/bin/python" -m pip install -q -r requirements.txt
"$VENV/bin/python" -m pip install -q --no-deps "mrcal==2.5.2.post1"
PYTHONWARNINGS=ignore "$VENV/bin/python" -m pip install -q --no-deps --no-build-isolation -e .
"$VENV/bin/python" -c "import mrcal, h5py, cv2, scipy; import gi; gi.require_version('Aravis', '0.8'); from gi.repository import Aravis"

# 4. Test data: OpenCV's real stereo chessboard images (left01..14.jpg, right01..14.jpg; 9x6 inner corners)
#    from Debian's opencv-doc, unpacked (not installed) into $VENV/share/opencv-examples. Optional: the
#    calibration test says it skips when they are absent.
OCV="$VENV/share/opencv-examples"
if [[ ! -f "$OCV/left01.jpg" ]]; then
  tmp=$(mktemp -d)
  if (cd "$tmp" && apt-get download -qq opencv-doc 2>/dev/null && dpkg -x opencv-doc_*.deb x); then
    mkdir -p "$OCV" && cp "$tmp"/x/usr/share/doc/opencv-doc/examples/data/{left,right}[0-9][0-9].jpg "$OCV"/
  else
    echo "firerig setup: note: could not fetch opencv-doc (real chessboard images); test_calib_images will skip" >&2
  fi
  rm -rf "$tmp"
fi
echo "$want" > "$STAMP"
compile_kernels
echo "firerig setup: done"
