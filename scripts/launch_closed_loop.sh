#!/usr/bin/env bash
# Launch the closed loop of Figure 6.1 -- stage_sim, reference, inverse_filter,
# controller -- as separate processes, record it with the recorder, and stop it all
# after DURATION simulated seconds (or on Ctrl-C).  Exit status: 0 if every node
# ended cleanly, 1 if one failed, 2 on bad arguments, 130 when interrupted.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_graph.sh"

usage() {
    cat <<USAGE
usage: $(basename "$0") --bag DIR|--no-record [--controller pi|p|onoff|h2|hinf] [--filter model|linear|none]
                        [--duration SIM_SECONDS] [--params FILE] [--domain-id N]
                        [--discovery-range LOCALHOST|SUBNET|SYSTEM_DEFAULT] [--timeout S]
  --bag DIR          bag folder to record into (must not exist)
  --no-record        run without the recorder (for benchmarks)
  --controller TYPE  override controller.type of the params file
  --filter TYPE      override filter.type of the params file
  --duration T       simulated seconds to run (default 4.0)
  --params FILE      closed-loop params file (default config/closed_loop.yaml)
  --domain-id N      ROS_DOMAIN_ID (default: a private one; env AFM_DOMAIN_ID)
  --discovery-range  ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST; env AFM_DISCOVERY_RANGE)
  --timeout S        wall seconds each node may take to come up (default 180)
USAGE
}

RECORD=1 BAG="" CONTROLLER="" FILTER="" DURATION="4.0" PARAMS="$AFM_REPO/config/closed_loop.yaml" TIMEOUT=180
while (( $# )); do
    case "$1" in
        --bag) BAG="${2:?--bag needs a folder}"; shift 2 ;;
        --no-record) RECORD=0; shift ;;
        --controller) CONTROLLER="${2:?--controller needs a type}"; shift 2 ;;
        --filter) FILTER="${2:?--filter needs a type}"; shift 2 ;;
        --duration) DURATION="${2:?--duration needs seconds}"; shift 2 ;;
        --params) PARAMS="${2:?--params needs a file}"; shift 2 ;;
        --domain-id) AFM_DOMAIN_ID="${2:?--domain-id needs a number}"; shift 2 ;;
        --discovery-range) AFM_DISCOVERY_RANGE="${2:?--discovery-range needs a value}"; shift 2 ;;
        --timeout) TIMEOUT="${2:?--timeout needs seconds}"; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "error: unknown argument '$1'" >&2; usage >&2; exit 2 ;;
    esac
done
if (( RECORD )); then
    [[ -n "$BAG" ]] || { echo "error: --bag DIR (or --no-record) is required" >&2; usage >&2; exit 2; }
    [[ -e "$BAG" ]] && { echo "error: bag $BAG exists already; choose a new folder" >&2; exit 2; }
fi
[[ -f "$PARAMS" ]] || { echo "error: params file $PARAMS not found" >&2; exit 2; }
case "$CONTROLLER" in ""|pi|p|onoff|h2|hinf) ;; *) echo "error: --controller must be pi, p, onoff, h2 or hinf, got '$CONTROLLER'" >&2; exit 2 ;; esac
case "$FILTER" in ""|model|linear|none) ;; *) echo "error: --filter must be model, linear or none, got '$FILTER'" >&2; exit 2 ;; esac
[[ "$DURATION" =~ ^[0-9]*\.?[0-9]+([eE][-+]?[0-9]+)?$ ]] && awk "BEGIN{exit !($DURATION > 0)}" \
    || { echo "error: --duration must be a positive number of seconds, got '$DURATION'" >&2; exit 2; }
[[ "$DURATION" == *.* || "$DURATION" == *[eE]* ]] || DURATION="$DURATION.0"

BIN="$(afm_find_bin)"
afm_private_dds
afm_setup
echo "closed loop on ROS_DOMAIN_ID=$ROS_DOMAIN_ID ($ROS_AUTOMATIC_DISCOVERY_RANGE), logs in $AFM_LOGS"

P=(--ros-args --params-file "$PARAMS")
if (( RECORD )); then
    afm_start recorder "$BIN/recorder" --ros-args -p "output:=$BAG"
    afm_wait_line recorder 'recorder ready' "$TIMEOUT"
fi
# Downstream nodes first; the stage last, once the recorder sees their publishers.
afm_start controller "$BIN/controller" "${P[@]}" ${CONTROLLER:+-p "controller.type:=$CONTROLLER"}
afm_start inverse_filter "$BIN/inverse_filter" "${P[@]}" ${FILTER:+-p "filter.type:=$FILTER"}
afm_start reference "$BIN/reference" "${P[@]}"
afm_wait_line inverse_filter 'inverse_filter ready' "$TIMEOUT"
afm_wait_line reference 'reference ready' "$TIMEOUT"
afm_wait_line controller 'controller ready' "$TIMEOUT"
if (( RECORD )); then
    for topic in /controller/command /stage/field_command /controller/reference; do
        afm_wait_line recorder "publishers on $topic\$" "$TIMEOUT"
    done
fi
# The stage holds its first measurement until reference, controller (and the
# recorder) subscribe to it, and the recorder to the truth.
afm_start stage_sim "$BIN/stage_sim" "${P[@]}" -p "run.duration:=$DURATION" \
    -p "start.measurement_subscribers:=$(( 2 + RECORD ))" -p "start.truth_subscribers:=$RECORD"

afm_wait_line stage_sim 'stage_sim ready' "$TIMEOUT"
echo "running ${DURATION} s of simulated time ..."
STAGE_PID="$(afm_pid stage_sim)"
while kill -0 "$STAGE_PID" 2>/dev/null; do
    for name in controller inverse_filter reference $( (( RECORD )) && echo recorder ); do
        if ! kill -0 "$(afm_pid "$name")" 2>/dev/null; then
            echo "error: $name stopped during the run; its log ends:" >&2
            tail -n 10 "$AFM_LOGS/$name.log" >&2
            AFM_FAILED=1
            break 2
        fi
    done
    sleep 0.2
done
afm_stop stage_sim controller inverse_filter reference recorder
grep -h 'run complete' "$AFM_LOGS/stage_sim.log" | sed 's/.*\]: //' || true
if (( RECORD )); then
    grep -h 'recorder closed' "$AFM_LOGS/recorder.log" | sed 's/.*\]: //' || true
    afm_keep_logs "$BAG"
fi
exit "$AFM_FAILED"
