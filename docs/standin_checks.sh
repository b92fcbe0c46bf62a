#!/usr/bin/env bash
# What the stand-in issue asks to be measured, closed loop with `doraemon record` over
# 20 episodes of 10 houses (seeds 40-49, 2 episodes each) at 320x180:
#   1. turning off the dorsal stream or CoDe-VLM changes the actions (perfect stand-in);
#   2. TopK 4 vs 12 changes the Exec prompts;
#   3. the noisy profile injects every error kind, counted by eval (vlm_injected_*).
# Usage: docs/standin_checks.sh [OUT_DIR]   (default: standin-checks/)
set -euo pipefail
out=${1:-standin-checks}
doraemon=${DORAEMON:-.venv/bin/doraemon}
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
common=(--house-seeds 40-49 --episodes 2 --workers 2 --set sim.width=320 --set sim.height=180)
"$doraemon" record "${common[@]}" --out "$out/ablations"
"$doraemon" record "${common[@]}" --out "$out/ablations" --set ablation.dorsal_stream=false
"$doraemon" record "${common[@]}" --out "$out/ablations" --set ablation.code_vlm=false
"$doraemon" eval "$out"/ablations/*.mcap --no-paper-aori --action-changes \
    --by vlm_backend,ablation.dorsal_stream,ablation.code_vlm
"$doraemon" record "${common[@]}" --out "$out/topk" --grid retrieval.top_k=4,12
"$doraemon" eval "$out"/topk/*.mcap --no-paper-aori --action-changes --by retrieval.top_k
"$doraemon" record "${common[@]}" --out "$out/noisy" --set vlm.standin.profile=noisy
"$doraemon" eval "$out"/noisy/*.mcap --no-paper-aori --out "$out/noisy.parquet" --force
.venv/bin/python - "$out/noisy.parquet" <<'PY'
import sys
import pandas as pd
rows = pd.read_parquet(sys.argv[1])
cols = [c for c in rows.columns if c.startswith("vlm_injected_")]
print("noisy profile, injected errors over", len(rows), "episodes:")
for c in cols:
    print(f"  {c}: {int(rows[c].sum())} (in {int((rows[c] > 0).sum())} episodes)")
PY
