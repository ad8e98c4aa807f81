#!/usr/bin/env bash
# Replay a recorded bag.  Plain playback publishes the bag's topics with their
# recorded timing; --into-stage feeds the bag's recorded field commands into a fresh
# stage_sim with other parameters, in lockstep, and records that new run.
# Exit status: 0 when the replay ended cleanly, 1 if a node failed, 2 on bad
# arguments, 130 when interrupted.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_graph.sh"

usage() {
    cat <<USAGE
usage: $(basename "$0") --bag BAG [--rate R] [--loop] [--clock] [--start-offset S]
                        [--topics "T1 T2 ..."] [--domain-id N] [--discovery localhost|subnet]
       $(basename "$0") --bag BAG --into-stage PARAMS --record OUT [--domain-id N] ...
  --bag BAG            the recorded bag to play
  --rate R             playback speed factor (default 1.0)
  --loop               start again at the end
  --clock              publish /clock with the bag's timeline
  --start-offset S     skip the first S seconds of the bag
  --topics "T ..."     topics to publish (default: all but /clock, /parameter_events)
  --allow-damaged      play around damaged parts of the bag (default: refuse it, exit 1)
  --into-stage PARAMS  feed the recorded /stage/field_command into a stage_sim with
                       these parameters (lockstep, paced by its measurement) ...
  --record OUT         ... and record that run into OUT (must not exist)
  --domain-id N        ROS_DOMAIN_ID (default: env AFM_DOMAIN_ID, an exported
                       ROS_DOMAIN_ID, else a private one in 1..101)
  --discovery D        localhost (default) or subnet: where the nodes find each other
  --timeout S          wall seconds each node may take to come up (default 180)
USAGE
}

SOURCE_BAG="" RATE=1.0 LOOP=false CLOCK=false OFFSET=0.0 TOPICS="" STAGE_PARAMS="" OUT=""
DAMAGED=false
while (( $# )); do
    case "$1" in
        --bag) SOURCE_BAG="${2:?--bag needs a bag}"; shift 2 ;;
        --rate) RATE="${2:?--rate needs a factor}"; shift 2 ;;
        --loop) LOOP=true; shift ;;
        --allow-damaged) DAMAGED=true; shift ;;
        --clock) CLOCK=true; shift ;;
        --start-offset) OFFSET="${2:?--start-offset needs seconds}"; shift 2 ;;
        --topics) TOPICS="${2:?--topics needs names}"; shift 2 ;;
        --into-stage) STAGE_PARAMS="${2:?--into-stage needs a params file}"; shift 2 ;;
        --record) OUT="${2:?--record needs a folder}"; shift 2 ;;
        --domain-id) AFM_DOMAIN_ID="${2:?--domain-id needs a number}"; shift 2 ;;
        --discovery) afm_discovery "${2:-}" || exit 2; shift 2 ;;
        --timeout) TIMEOUT="${2:?--timeout needs seconds}"; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "error: unknown argument '$1'" >&2; usage >&2; exit 2 ;;
    esac
done
[[ -n "$SOURCE_BAG" ]] || { echo "error: --bag BAG is required" >&2; usage >&2; exit 2; }
[[ -e "$SOURCE_BAG" ]] || { echo "error: bag $SOURCE_BAG does not exist" >&2; exit 2; }
for value in "$RATE" "$OFFSET"; do
    [[ "$value" =~ ^[0-9]*\.?[0-9]+([eE][-+]?[0-9]+)?$ ]] || { echo "error: --rate and --start-offset must be numbers, got '$value'" >&2; exit 2; }
done
[[ "$RATE" == *.* || "$RATE" == *[eE]* ]] || RATE="$RATE.0"
[[ "$OFFSET" == *.* || "$OFFSET" == *[eE]* ]] || OFFSET="$OFFSET.0"
if [[ -n "$STAGE_PARAMS" ]]; then
    [[ -f "$STAGE_PARAMS" ]] || { echo "error: params file $STAGE_PARAMS not found" >&2; exit 2; }
    [[ -n "$OUT" ]] || { echo "error: --into-stage needs --record OUT" >&2; exit 2; }
    [[ ! -e "$OUT" ]] || { echo "error: bag $OUT exists already; choose a new folder" >&2; exit 2; }
fi
topic_list="['']"
if [[ -n "$TOPICS" ]]; then
    topic_list="[$(printf "'%s'," $TOPICS | sed 's/,$//')]"
fi

BIN="$(afm_find_bin)"
afm_private_dds
afm_setup
echo "replay on ROS_DOMAIN_ID=$ROS_DOMAIN_ID ($AFM_DDS_SCOPE), logs in $AFM_LOGS"

if [[ -z "$STAGE_PARAMS" ]]; then
    afm_start replay "$BIN/replay" --ros-args -p "bag:=$SOURCE_BAG" -p "rate:=$RATE" \
        -p "loop:=$LOOP" -p "clock:=$CLOCK" -p "start_offset:=$OFFSET" -p "topics:=$topic_list" \
        -p "allow_damaged:=$DAMAGED"
    afm_wait_line replay 'replay ready' "$TIMEOUT"
    echo "playing $SOURCE_BAG ..."
    status=0; wait "$(afm_pid replay)" || status=$?
    afm_forget replay
    grep -h 'replay done' "$AFM_LOGS/replay.log" | sed 's/.*\]: //' || true
    if (( status != 0 )); then tail -n 5 "$AFM_LOGS/replay.log" >&2; exit 1; fi
    exit 0
fi

# Recorded field commands into a new stage: recorder, replay (paced), then the stage.
RECORD=1 BAG="$OUT"
afm_start_recorder
afm_start replay "$BIN/replay" --ros-args -p "bag:=$SOURCE_BAG" -p pace:=topic \
    -p "topics:=['/stage/field_command']" -p "allow_damaged:=$DAMAGED"
afm_wait_line replay 'replay ready' "$TIMEOUT"
afm_wait_recorder_sees /stage/field_command
afm_start stage_sim "$BIN/stage_sim" --ros-args --params-file "$STAGE_PARAMS" \
    -p start.measurement_subscribers:=2 -p start.truth_subscribers:=1
afm_wait_line stage_sim 'stage_sim ready' "$TIMEOUT"
echo "feeding the field commands of $SOURCE_BAG into the stage ..."
status=0; wait "$(afm_pid replay)" || status=$?
afm_forget replay
(( status == 0 )) || { echo "error: replay failed; its log ends:" >&2; tail -n 5 "$AFM_LOGS/replay.log" >&2; AFM_FAILED=1; }
afm_stop stage_sim recorder
grep -h 'replay done' "$AFM_LOGS/replay.log" | sed 's/.*\]: //' || true
grep -h 'recorder closed' "$AFM_LOGS/recorder.log" | sed 's/.*\]: //' || true
afm_keep_logs "$OUT"
exit "$AFM_FAILED"
