#!/usr/bin/env bash
# make demo: record a simulated take, reconstruct it, compare a held-out view, print the figures.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-out/demo}
FRAMES=${FRAMES:-3}
RIG=${RIG:-rigs/sim-5cam.toml}
F=.venv/bin/firerig
mkdir -p "$OUT"
rm -rf "$OUT/take.h5" "$OUT/density.h5" "$OUT/chessboard.h5" "$OUT/cameras"
start=$(date +%s)
echo "== 1. record $FRAMES framesets from the simulated rig $RIG"
$F record "$RIG" --frames "$FRAMES" -o "$OUT/take.h5"
echo "== 2. calibrate: a simulated chessboard take, then mrcal (OPENCV8) on its corners"
$F sim-chessboard "$RIG" --views 40 -o "$OUT/chessboard.h5"
$F calibrate "$OUT/chessboard.h5" -o "$OUT/cameras"
$F calibrate --report "$OUT/cameras" | sed -n '4,11p'
echo "== 3. reconstruct (spacetime preset, recon.spacetime: camera poses refined from the take, then per window of timesteps a voxel density inside the visual hull fitted to the images with per-view gains, each timestep warm-started from the previous one advected by the estimated velocity)"
$F reconstruct "$OUT/take.h5" --cameras "$OUT/cameras" -o "$OUT/density.h5"
echo "== 4. held-out view: rendered reconstruction beside the simulator's image"
$F evaluate "$OUT/density.h5" --take "$OUT/take.h5" --cameras "$OUT/cameras" --png "$OUT/heldout.png"
echo "== outputs in $OUT/: take.h5 (recording), chessboard.h5, cameras/ (calibrated models + report), density.h5 (density sequence), heldout.png"
echo "== demo took $(( $(date +%s) - start )) s"
