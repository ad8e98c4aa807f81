#!/usr/bin/env bash
# Launch the closed loop of Figure 6.1 -- stage_sim, reference, inverse_filter,
# controller -- as separate processes, record it with the recorder, and stop it all
# after DURATION simulated seconds (or on Ctrl-C).  Exit status: 0 if every node
# ended cleanly, 1 if one failed, 2 on bad arguments, 3 if the run was touched (the
# stage's watchdog stepped it or a controller joined it: a WARNING says how; it is no
# longer the offline engine's run), 130 when interrupted.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_graph.sh"

usage() {
    cat <<USAGE
usage: $(basename "$0") --bag DIR|--no-record [--controller pi|p|onoff|h2|hinf]
                        [--filter model|linear|none] [--duration SIM_SECONDS] [--params FILE]
                        [--domain-id N] [--discovery localhost|subnet] [--timeout S]
  --controller TYPE  override controller.type of the params file
  --filter TYPE      override filter.type of the params file
$AFM_COMMON_USAGE
  (default params: config/closed_loop.yaml)
USAGE
}

CONTROLLER="" FILTER="" PARAMS="$AFM_REPO/config/closed_loop.yaml"
own_option() {
    AFM_SHIFT=2
    case "$1" in
        --controller) CONTROLLER="${2:?--controller needs a type}" ;;
        --filter) FILTER="${2:?--filter needs a type}" ;;
        *) AFM_SHIFT=0 ;;
    esac
}
afm_parse_options own_option "$@"
afm_check_common || exit 2
case "$CONTROLLER" in ""|pi|p|onoff|h2|hinf) ;; *) echo "error: --controller must be pi, p, onoff, h2 or hinf, got '$CONTROLLER'" >&2; exit 2 ;; esac
case "$FILTER" in ""|model|linear|none) ;; *) echo "error: --filter must be model, linear or none, got '$FILTER'" >&2; exit 2 ;; esac

BIN="$(afm_find_bin)"
afm_private_dds
afm_setup
echo "closed loop on ROS_DOMAIN_ID=$ROS_DOMAIN_ID ($AFM_DDS_SCOPE), logs in $AFM_LOGS"

P=(--ros-args --params-file "$PARAMS")
afm_start_recorder
# Downstream nodes first; the stage last, once the recorder sees their publishers.
afm_start controller "$BIN/controller" "${P[@]}" ${CONTROLLER:+-p "controller.type:=$CONTROLLER"}
afm_start inverse_filter "$BIN/inverse_filter" "${P[@]}" ${FILTER:+-p "filter.type:=$FILTER"}
afm_start reference "$BIN/reference" "${P[@]}"
afm_wait_line inverse_filter 'inverse_filter ready' "$TIMEOUT"
afm_wait_line reference 'reference ready' "$TIMEOUT"
# A controller designs only once it has read the stage's mode (design.delay_steps -1)
# or actuator (plant.source: stage): the stage starts as soon as it says it waits for it.
afm_wait_line controller 'controller ready|waiting for stage' "$TIMEOUT"
afm_wait_recorder_sees /controller/command /stage/field_command /controller/reference
# The first measurement waits for reference and controller (and the recorder) to
# subscribe, and the truth for the recorder.
afm_start stage_sim "$BIN/stage_sim" "${P[@]}" -p "run.duration:=$DURATION" \
    -p "start.measurement_subscribers:=$(( 2 + RECORD ))" -p "start.truth_subscribers:=$RECORD"
afm_wait_line stage_sim 'stage_sim ready' "$TIMEOUT"
afm_wait_line controller 'controller ready' "$TIMEOUT"
afm_run_until_stage_ends
exit "$(afm_exit_status)"
