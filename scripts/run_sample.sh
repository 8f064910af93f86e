#!/usr/bin/env bash
# README command 1: set up if needed, then run the main job on the embedded sample scene.
# Usage: run_sample.sh [OUT_DIR [extra batch options]]; a rerun reuses finished stages (OUT_DIR/cache).
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
OUT="${1:-$REPO/output/sample}"
CASE="$REPO/sample_scenes/performer"
exec "$PY" "$REPO/scripts/sportreg_batch.py" --reference "$REPO/sample_scenes/sample_swing.bvh" --out "$OUT" \
    --masks "$CASE/truth.npz" --camera "$CASE/case.json" --video "$CASE/video.mp4" --truth "$CASE" --workers 2 \
    "${@:2}"
