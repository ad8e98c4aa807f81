#!/usr/bin/env bash
# Regenerate the committed reference bags in bags/: the offline engine (afm-sim) on
# config/closed_loop.yaml, 4 s of the constant-ramp-constant-sine reference, every
# 5th step kept (2 kHz) so each bag stays well under 2 MB.  Refuses to overwrite.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
BIN="${AFM_BIN:-.venv/bin}"
for run in pi:model h2:model hinf:model hinf:linear; do
    controller="${run%%:*}" filter="${run##*:}"
    "$BIN/afm-sim" --params config/closed_loop.yaml --controller "$controller" \
        --filter "$filter" --duration 4.0 --after 2.0 --decimation 5 \
        --bag "bags/${controller}_${filter}_crcs"
done
