#!/usr/bin/env bash
# The evaluation figures of docs/guides/analysis.md, drawn by `doraemon eval --plots` from a
# golden log with today's code: docs/eval_trajectory.png and docs/eval_series.png.
#
# Example (from the repository root):
#
#     docs/screenshots/make_plots.sh                 # the default golden log
#     docs/screenshots/make_plots.sh LOG.mcap
set -euo pipefail
cd "$(dirname "$0")/../.."
log=${1:-fixtures/golden/house5_ep002_seed4798071711077901425_cfgfad94903.mcap}
doraemon=${DORAEMON:-.venv/bin/doraemon}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
"$doraemon" eval "$log" --plots "$out" >/dev/null
stem=$(basename "$log" .mcap)
cp "$out/trajectory_$stem.png" docs/eval_trajectory.png
cp "$out/series_$stem.png" docs/eval_series.png
echo "wrote docs/eval_trajectory.png and docs/eval_series.png from $log"
