#!/usr/bin/env bash
# Launch an open-loop excitation run -- stage_sim driven by field_source (triangle,
# sine, the loop family or a CSV field) -- record it, and stop after DURATION
# simulated seconds (or on Ctrl-C).  Exit status: 0 if every node ended cleanly,
# 1 if one failed, 2 on bad arguments, 3 if the watchdog touched the run (a WARNING says
# how), 130 when interrupted.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_graph.sh"

usage() {
    cat <<USAGE
usage: $(basename "$0") --bag DIR|--no-record [--waveform triangle|sine|loops|csv]
                        [--amplitude V_PER_M] [--frequency HZ] [--offset V_PER_M] [--csv FILE]
                        [--duration SIM_SECONDS] [--params FILE] [--domain-id N]
                        [--discovery localhost|subnet] [--timeout S]
  --waveform KIND    field_source waveform.type (default triangle, thesis Chapter 7)
  --amplitude E      waveform.amplitude, V/m (default 2.5e6)
  --frequency F      waveform.frequency, Hz (default 2.79)
  --offset E0        waveform.offset, V/m (default 0)
  --csv FILE         waveform.csv_path for --waveform csv (columns t, E)
$AFM_COMMON_USAGE
  (default params: config/stage.yaml)
USAGE
}

WAVEFORM=triangle AMPLITUDE=2.5e6 FREQUENCY=2.79 OFFSET=0.0 CSV="" PARAMS="$AFM_REPO/config/stage.yaml"
own_option() {
    AFM_SHIFT=2
    case "$1" in
        --waveform) WAVEFORM="${2:?--waveform needs a kind}" ;;
        --amplitude) AMPLITUDE="${2:?--amplitude needs V/m}" ;;
        --frequency) FREQUENCY="${2:?--frequency needs Hz}" ;;
        --offset) OFFSET="${2:?--offset needs V/m}" ;;
        --csv) CSV="${2:?--csv needs a file}" ;;
        *) AFM_SHIFT=0 ;;
    esac
}
afm_parse_options own_option "$@"
afm_check_common || exit 2
as_double() {  # rcl reads 3e6 as a string: give every number a decimal point
    if ! [[ "$2" =~ ^[-+]?[0-9]*\.?[0-9]+([eE][-+]?[0-9]+)?$ ]]; then
        echo "error: $1 must be a number, got '$2'" >&2; exit 2
    fi
    if [[ "$2" == *.* ]]; then echo "$2"; else echo "$2" | sed -E 's/^([-+]?[0-9]+)/\1.0/'; fi
}
AMPLITUDE="$(as_double --amplitude "$AMPLITUDE")"
FREQUENCY="$(as_double --frequency "$FREQUENCY")"
OFFSET="$(as_double --offset "$OFFSET")"

BIN="$(afm_find_bin)"
afm_private_dds
afm_setup
echo "open loop on ROS_DOMAIN_ID=$ROS_DOMAIN_ID ($AFM_DDS_SCOPE), logs in $AFM_LOGS"

afm_start_recorder
afm_start field_source "$BIN/field_source" --ros-args -p "waveform.type:=$WAVEFORM" \
    -p "waveform.amplitude:=$AMPLITUDE" -p "waveform.frequency:=$FREQUENCY" \
    -p "waveform.offset:=$OFFSET" ${CSV:+-p "waveform.csv_path:=$CSV"}
afm_wait_line field_source 'field_source ready' "$TIMEOUT"
afm_wait_recorder_sees /stage/field_command
afm_start stage_sim "$BIN/stage_sim" --ros-args --params-file "$PARAMS" \
    -p "run.duration:=$DURATION" -p "start.measurement_subscribers:=$(( 1 + RECORD ))" \
    -p "start.truth_subscribers:=$RECORD"
afm_wait_line stage_sim 'stage_sim ready' "$TIMEOUT"
afm_run_until_stage_ends
exit "$(afm_exit_status)"
