#!/usr/bin/env bash
# The README's ablation table: the paper's Table 3 switches on 20 houses the tests never use
# (seeds 100-119), 2 episodes each, with the perfect stand-in at 320x180 (the camera's field of
# view and every agent parameter as the paper's; only the pixel count is smaller). About 15 min
# on 2 quiet cores. Usage: docs/ablation_table.sh [OUT_DIR]   (default: ablation/)
set -euo pipefail
out=${1:-ablation}
doraemon=${DORAEMON:-.venv/bin/doraemon}
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
common=(--house-seeds 100-119 --episodes 2 --out "$out" --workers 2 --set sim.width=320
        --set sim.height=180)
"$doraemon" record "${common[@]}"
"$doraemon" record "${common[@]}" --set ablation.dorsal_stream=false
"$doraemon" record "${common[@]}" --set ablation.code_vlm=false
"$doraemon" record "${common[@]}" --set ablation.nav_ensurance=false
"$doraemon" eval "$out"/*.mcap --workers 2 --out "$out/results.parquet" --force \
    --by vlm_backend,ablation.dorsal_stream,ablation.code_vlm,ablation.nav_ensurance \
    --action-changes
