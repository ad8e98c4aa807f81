#!/usr/bin/env bash
# make demo: the main job.  H-infinity with the model-inverse filter tracks the
# thesis's constant-ramp-constant-sine reference on the truth stage (N = 80, thermal
# activation, 60 Hz and broadband sensor noise) as four ROS 2 processes, recorded by
# the recorder into bags/demo/; then afm-compare puts that run beside the committed
# reference runs (PI with the model inverse, H-infinity with linear scaling) and
# prints the table and where the plots are.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
BIN="${AFM_BIN:-.venv/bin}"
DURATION="${DEMO_DURATION:-4.0}"
stamp="$(date -u +%Y%m%d_%H%M%S)"
run="bags/demo/hinf_model_$stamp"
report="bags/demo/compare_$stamp"
mkdir -p bags/demo

echo "== 1/2  closed loop on the ROS graph: H-infinity + model inverse, ${DURATION} s simulated"
AFM_BIN="$BIN" bash scripts/launch_closed_loop.sh --controller hinf --filter model \
    --duration "$DURATION" --bag "$run"
"$BIN/afm-bag" info "$run"

echo
echo "== 2/2  comparison with the committed reference runs (offline engine, 2 kHz)"
"$BIN/afm-compare" "$run" bags/pi_model_crcs bags/hinf_linear_crcs --after 2.0 \
    --labels "ROS graph: hinf / model" "pi / model (bags/pi_model_crcs)" \
             "hinf / linear (bags/hinf_linear_crcs)" \
    --output "$report"
echo
echo "recorded run: $run"
echo "plots and report: $report/report.md"
