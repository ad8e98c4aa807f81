#!/usr/bin/env bash
# Launch the virtual AFM scan on the ROS graph -- the scanner and, in the namespaces /x
# and /y, each axis's stage_sim, controller and inverse_filter; with --z-loop also the
# tube's in /z, its controller taking the cantilever's deflection (--mode tapping: the
# tapping lever's amplitude) -- record it (MCAP), stop
# it when the raster is done (or on Ctrl-C), and write afm-scan's output folder from the
# recording.  --composed: the same nodes in one process (afm-scan --record, the nodes of
# afm-scan-graph), recorded from inside it and imaged in it.  Takes afm-scan's options.
# Exit status: 0 if every node ended cleanly, 1 if one failed, 2 on bad arguments, 3 if
# the run was touched (a stage's watchdog stepped it or a controller joined it: the image
# is formed and says so, but it is no longer the offline engine's), 130 when interrupted
# (the lines done are written).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_graph.sh"

usage() {
    cat <<USAGE
usage: $(basename "$0") --bag DIR --output DIR [--params FILE] [--sample NAME|FILE]
                        [--set NAME=VALUE]... [--size X [Y]] [--offset X Y] [--lines N]
                        [--pixels M] [--line-rate HZ] [--controller pi|p|onoff|h2|hinf|none]
                        [--filter model|linear] [--z-loop | --mode contact|tapping]
                        [--z-controller pi|p|h2|hinf] [--z-filter model|linear]
                        [--composed] [--force]
                        [--domain-id N] [--discovery localhost|subnet] [--timeout S]
  afm-scan's options (sizes in m); --output DIR receives scan.gwy, the PNGs, metrics.json
  and report.md, formed from the recording in --bag DIR; --composed runs the nodes in one
  process (afm-scan --record: afm-scan-graph's nodes), recorded and imaged inside it
$AFM_COMMON_USAGE
  (default params: config/scan.yaml; --duration is the raster's own and is not taken)
USAGE
}

PARAMS="$AFM_REPO/config/scan.yaml" OUTPUT="" CONTROLLER="" FORCE=0 COMPOSED=0
declare -a SCAN_ARGS=()
own_option() {
    AFM_SHIFT=2
    case "$1" in
        --output) OUTPUT="${2:?--output needs a folder}" ;;
        --controller) CONTROLLER="${2:?--controller needs a type}"; SCAN_ARGS+=("$1" "$2") ;;
        --z-loop) SCAN_ARGS+=("$1"); AFM_SHIFT=1 ;;
        --sample|--mode|--feedforward|--z-feedforward|--set|--lines|--pixels|--line-rate|--filter|--z-controller|--z-filter)
            SCAN_ARGS+=("$1" "${2:?$1 needs a value}") ;;
        --offset) SCAN_ARGS+=("$1" "${2:?--offset needs X Y}" "${3:?--offset needs X Y}"); AFM_SHIFT=3 ;;
        --size)
            SCAN_ARGS+=("$1" "${2:?--size needs X [Y]}")
            if [[ $# -ge 3 && "$3" != --* ]]; then SCAN_ARGS+=("$3"); AFM_SHIFT=3; fi ;;
        --force) FORCE=1; AFM_SHIFT=1 ;;
        --composed) COMPOSED=1; AFM_SHIFT=1 ;;
        --duration) echo "error: --duration: a scan lasts as long as its raster" >&2; exit 2 ;;
        --no-record) echo "error: a scan is formed from its recording: give --bag DIR" >&2; exit 2 ;;
        *) AFM_SHIFT=0 ;;
    esac
}
afm_parse_options own_option "$@"
afm_check_common || exit 2
[[ -n "$OUTPUT" ]] || { echo "error: --output DIR is required" >&2; exit 2; }
(( FORCE )) && SCAN_ARGS+=(--force)

BIN="$(afm_find_bin)"
afm_private_dds
afm_setup
form_image() {
    # afm-scan's output folder from the recording (the lines done, if stopped early).
    "$BIN/afm-scan" --params "$PARAMS" "${SCAN_ARGS[@]}" --bag "$BAG" --output "$OUTPUT" --quiet
}
# Ctrl-C: stop the graph, keep the bag, and still form the image of the lines done.
trap 'trap "" INT TERM; set +e; echo "interrupted: stopping the graph" >&2; afm_stop_all;
      afm_keep_logs "$BAG"; [[ -d "$BAG" ]] && form_image; afm_cleanup; exit 130' INT TERM
# One parameter file for the whole graph, checked as afm-scan checks a scan.
GRAPH="$AFM_LOGS/graph.yaml"
# The output folder is refused now, not after the scan, if it holds a scan already.
if (( ! FORCE )) && [[ -e "$OUTPUT/scan.gwy" ]]; then
    echo "error: $OUTPUT already holds scan.gwy; refusing to overwrite (use --force)" >&2; exit 2
fi

composed_report() {
    # What afm-scan said in its log: its errors and warnings on stderr, the rest on stdout.
    local log="$AFM_LOGS/scan_graph.log"
    grep -h '^afm-scan: ' "$log" | grep -v -e '^afm-scan: error: ' -e '^afm-scan: WARNING: ' |
        sed 's/^afm-scan: recorded /recorded /' || true
    grep -h -e '^afm-scan: error: ' -e '^afm-scan: WARNING: ' "$log" >&2 || true
}
run_composed() {
    # One process, afm-scan --record: it writes the graph's file, runs the nodes composed
    # (afm-scan-graph's), records them from inside and forms the output from the bag; no
    # second afm-scan to start (docs/benchmarks.md). It says its own errors, and on Ctrl-C
    # it still forms the lines done: a stop waits for it.
    AFM_OWN_ERRORS=(scan_graph) AFM_STOP_TENTHS=6000
    echo "scan on ROS_DOMAIN_ID=$ROS_DOMAIN_ID ($AFM_DDS_SCOPE), its nodes composed in one" \
         "process, logs in $AFM_LOGS"
    afm_start scan_graph "$BIN/afm-scan" --params "$PARAMS" "${SCAN_ARGS[@]}" \
        --graph-params "$GRAPH" --record "$BAG" --output "$OUTPUT" --quiet
    trap 'trap "" INT TERM; set +e; echo "interrupted: stopping the graph" >&2; afm_stop_all;
          composed_report; afm_keep_logs "$BAG"; afm_cleanup; exit 130' INT TERM
    echo "scanning ..."
    afm_watch_until_ended scan_graph 'scan: ' scan_graph
    local status="${AFM_EXIT[scan_graph]:-1}"
    composed_report
    afm_keep_logs "$BAG"
    trap - INT TERM
    case "$status" in
        0) exit "$(afm_exit_status --quiet)" ;;  # afm-scan said what intervened, from the bag
        2|130) exit "$status" ;;
        *) echo "error: afm-scan exited with status $status; its log ends:" >&2
           tail -n 10 "$AFM_LOGS/scan_graph.log" >&2; exit 1 ;;
    esac
}
(( COMPOSED )) && run_composed

DURATION="$("$BIN/afm-scan" --params "$PARAMS" "${SCAN_ARGS[@]}" --graph-params "$GRAPH")" ||
    exit 2
echo "scan on ROS_DOMAIN_ID=$ROS_DOMAIN_ID ($AFM_DDS_SCOPE): $DURATION s of" \
     "simulated time, logs in $AFM_LOGS"

P=(--ros-args --params-file "$GRAPH")
start_nodes() {
    # The z loop is closed when the graph's file has the tube (--z-loop, or scan.z_loop).
    local axis
    local -a axes=(x y)
    if grep -q '^/z/stage_sim:' "$GRAPH"; then axes=(x y z); fi
    # What the tube's controller holds: the lever's deflection, or its amplitude in tapping
    # mode (the scanner section's scan.mode; no other parameter takes the value tapping).
    local lever=cantilever/deflection
    if grep -Eq "^ +mode: '?tapping'?\s*$" "$GRAPH"; then lever=cantilever/amplitude; fi
    # /diagnostics too: each node's counters say what intervened in the run (afm-scan --bag).
    AFM_RECORDER_ARGS="-p topics_regex:=^/((x|y|z|scan)/|diagnostics\$)" afm_start_recorder
    for axis in "${axes[@]}"; do
        if [[ "$axis" == z ]]; then
            # The tube's controller holds the lever's reading, not the tube's position.
            afm_start controller_z "$BIN/controller" "${P[@]}" -r __ns:=/z \
                -r "stage/measurement:=$lever"
            afm_start inverse_filter_z "$BIN/inverse_filter" "${P[@]}" -r __ns:=/z
            continue
        fi
        if [[ "$CONTROLLER" != none ]]; then
            afm_start "controller_$axis" "$BIN/controller" "${P[@]}" -r "__ns:=/$axis"
        fi
        afm_start "inverse_filter_$axis" "$BIN/inverse_filter" "${P[@]}" -r "__ns:=/$axis"
    done
    for axis in "${axes[@]}"; do
        afm_wait_line "inverse_filter_$axis" 'inverse_filter ready' "$TIMEOUT"
        if [[ "$CONTROLLER" != none || "$axis" == z ]]; then
            afm_wait_line "controller_$axis" 'controller ready|waiting for stage' "$TIMEOUT"
        fi
    done
    # Each stage's first measurement waits for its subscribers (controller, scanner, recorder).
    for axis in "${axes[@]}"; do
        afm_start "stage_$axis" "$BIN/stage_sim" "${P[@]}" -r "__ns:=/$axis"
    done
    # Open loop and the z loop: the scanner asks stages for their actuators: it starts after.
    afm_start scanner "$BIN/scanner" "${P[@]}"
    for axis in "${axes[@]}"; do afm_wait_line "stage_$axis" 'stage_sim ready' "$TIMEOUT"; done
    afm_wait_line scanner 'scanner ready' "$TIMEOUT"
    WATCHED=scanner ENDING=("${axes[@]/#/stage_}")
}
start_nodes

# Run until every stage ends its raster, watching every other node.
echo "scanning ..."
afm_watch_until_ended "$WATCHED" 'scan: ' "${ENDING[@]}"
afm_stop_all
grep -h -e 'recorder closed' -e 'recorded .* messages' "$AFM_LOGS"/*.log |
    sed -e 's/.*\]: //' -e 's/^afm-scan-graph: //' || true
afm_keep_logs "$BAG"
trap - INT TERM
form_image || AFM_FAILED=1
exit "$(afm_exit_status --quiet)"     # afm-scan said what intervened, from the bag
