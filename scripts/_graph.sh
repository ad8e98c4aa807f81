# Shared by the launch scripts: find the executables, start nodes with their logs,
# wait for a log line, stop everything this script started (by PID) and report.
# Sourced, not run.

AFM_REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

afm_find_bin() {
    # The executables: $AFM_BIN, a colcon install (lib/afm_stage), PATH, or the repo's .venv.
    if [[ -n "${AFM_BIN:-}" ]]; then echo "$AFM_BIN"; return; fi
    if [[ -n "${COLCON_PREFIX_PATH:-}" && -x "${COLCON_PREFIX_PATH%%:*}/afm_stage/lib/afm_stage/stage_sim" ]]; then
        echo "${COLCON_PREFIX_PATH%%:*}/afm_stage/lib/afm_stage"; return
    fi
    if [[ -x "$AFM_REPO/.venv/bin/stage_sim" ]]; then echo "$AFM_REPO/.venv/bin"; return; fi
    if command -v stage_sim >/dev/null 2>&1; then dirname "$(command -v stage_sim)"; return; fi
    echo "error: cannot find the afm_stage executables (run 'make venv', or set AFM_BIN)" >&2
    return 1
}

afm_check_domain() {
    # The domain the caller chose, if any, is one DDS can use.
    if [[ -n "${AFM_DOMAIN_ID:-}" ]] && ! [[ "$AFM_DOMAIN_ID" =~ ^[0-9]+$ && "$AFM_DOMAIN_ID" -le 232 ]]; then
        echo "error: --domain-id must be 0..232, got '$AFM_DOMAIN_ID'" >&2; return 2
    fi
    if [[ -z "${AFM_DOMAIN_ID:-}" && -n "${ROS_DOMAIN_ID:-}" ]] &&
            ! [[ "$ROS_DOMAIN_ID" =~ ^[0-9]+$ && "$ROS_DOMAIN_ID" -le 232 ]]; then
        echo "error: the exported ROS_DOMAIN_ID must be 0..232, got '$ROS_DOMAIN_ID'" >&2; return 2
    fi
    return 0
}

afm_private_dds() {
    # The caller's DDS domain (--domain-id, AFM_DOMAIN_ID, or an exported ROS_DOMAIN_ID),
    # else a private one in 1..101: the ids ROS documents as safe on Linux, and not the
    # default 0 every other ROS graph on the host shares.
    # LOCALHOST, the default, keeps every socket on the loopback through a Fast DDS profile:
    # the rmw's own LOCALHOST mode limits discovery, yet binds 0.0.0.0 and the LAN address.
    # AFM_DDS_SCOPE says which the nodes got.
    afm_check_domain || exit 2
    export ROS_DOMAIN_ID="${AFM_DOMAIN_ID:-${ROS_DOMAIN_ID:-$(( 1 + $$ % 101 ))}}"
    local range="${AFM_DISCOVERY_RANGE:-LOCALHOST}"
    AFM_DDS_SCOPE="$range"
    if [[ "$range" == LOCALHOST ]]; then
        if [[ "${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}" != rmw_fastrtps_cpp ]]; then
            AFM_DDS_SCOPE="LOCALHOST; $RMW_IMPLEMENTATION may bind every interface"
        elif [[ -n "${FASTRTPS_DEFAULT_PROFILES_FILE:-}" ]]; then
            AFM_DDS_SCOPE="LOCALHOST, with your FASTRTPS_DEFAULT_PROFILES_FILE"
        else
            export FASTRTPS_DEFAULT_PROFILES_FILE="$AFM_REPO/config/fastdds_loopback.xml"
            range=SYSTEM_DEFAULT        # the profile decides; the rmw adds nothing
            AFM_DDS_SCOPE="loopback only"
        fi
    fi
    export ROS_AUTOMATIC_DISCOVERY_RANGE="$range"
}

declare -a AFM_PIDS=() AFM_NAMES=()
# AFM_EXIT[NAME]: how each stopped node exited; AFM_OWN_ERRORS: nodes that say their own
# errors (a failed exit is theirs to report, not a log tail); AFM_STOP_TENTHS: how long a
# stop waits before SIGKILL, in 0.1 s.
declare -A AFM_EXIT=()
declare -a AFM_OWN_ERRORS=()
AFM_LOGS=""
AFM_FAILED=0

afm_start() {
    # afm_start NAME EXECUTABLE ARGS...: start a node in the background, output to its log.
    local name="$1"; shift
    "$@" >"$AFM_LOGS/$name.log" 2>&1 &
    AFM_PIDS+=("$!"); AFM_NAMES+=("$name")
}

afm_pid() {
    # "return 0", not "return": in the EXIT trap after a failed command a bare return
    # returns that command's status, and errexit would end the stop half way.
    local i
    for i in "${!AFM_NAMES[@]}"; do
        if [[ "${AFM_NAMES[$i]}" == "$1" ]]; then echo "${AFM_PIDS[$i]}"; return 0; fi
    done
    return 0
}

afm_wait_line() {
    # afm_wait_line NAME REGEX TIMEOUT_S: wait until NAME's log matches REGEX; fail if it dies.
    local name="$1" regex="$2" timeout="$3" pid waited=0
    pid="$(afm_pid "$name")"
    until grep -qE "$regex" "$AFM_LOGS/$name.log" 2>/dev/null; do
        if ! kill -0 "$pid" 2>/dev/null; then
            echo "error: $name exited before '$regex'; its log:" >&2
            tail -n 20 "$AFM_LOGS/$name.log" >&2
            return 1
        fi
        if (( waited >= timeout * 10 )); then
            echo "error: $name did not report '$regex' within $timeout s; its log:" >&2
            tail -n 20 "$AFM_LOGS/$name.log" >&2
            return 1
        fi
        sleep 0.1; waited=$(( waited + 1 ))
    done
}

afm_stop() {
    # afm_stop NAME...: stop each in turn (afm_stop_together for one name at a time).
    local name
    for name in "$@"; do afm_stop_together "$name"; done
}

afm_stop_together() {
    # afm_stop_together NAME...: SIGINT to all at once, wait up to 15 s for all, then
    # SIGKILL what is left; record non-zero exits. Stopping together saves a second a node.
    local name pid status i alive
    local -a pids=() names=()
    for name in "$@"; do
        pid="$(afm_pid "$name")"
        [[ -n "$pid" ]] || continue
        kill -INT "$pid" 2>/dev/null || true
        pids+=("$pid"); names+=("$name")
    done
    for (( i = 0; i < ${AFM_STOP_TENTHS:-150}; i++ )); do
        alive=0
        for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive=1; done
        (( alive )) || break
        sleep 0.1
    done
    for i in "${!pids[@]}"; do
        pid="${pids[$i]}"; name="${names[$i]}"
        if kill -0 "$pid" 2>/dev/null; then
            echo "warning: $name did not stop on SIGINT; killing it" >&2
            kill -KILL "$pid" 2>/dev/null || true
        fi
        status=0; wait "$pid" 2>/dev/null || status=$?
        AFM_EXIT["$name"]=$status
        if [[ " ${AFM_OWN_ERRORS[*]} " == *" $name "* ]]; then
            :
        elif (( status != 0 && status != 130 )); then
            echo "error: $name exited with status $status; its log ends:" >&2
            tail -n 10 "$AFM_LOGS/$name.log" >&2
            AFM_FAILED=1
        fi
        afm_forget "$name"
    done
}

afm_forget() {
    local i
    for i in "${!AFM_NAMES[@]}"; do
        if [[ "${AFM_NAMES[$i]}" == "$1" ]]; then unset 'AFM_PIDS[i]' 'AFM_NAMES[i]'; fi
    done
    AFM_PIDS=("${AFM_PIDS[@]}"); AFM_NAMES=("${AFM_NAMES[@]}")
}

afm_stop_all() {
    # Every node still running at once, then the recorder alone, so it has every
    # node's last message before it closes the bag.
    local name
    local -a nodes=()
    for name in "${AFM_NAMES[@]}"; do [[ "$name" == recorder ]] || nodes+=("$name"); done
    afm_stop_together "${nodes[@]}"
    afm_stop recorder
}

afm_keep_logs() {
    # afm_keep_logs DIR: copy the node logs next to the run (DIR/logs).
    if [[ -n "$1" && -d "$1" ]]; then mkdir -p "$1/logs" && cp "$AFM_LOGS"/*.log "$1/logs/"; fi
}

afm_exit_status() {
    # afm_exit_status [--quiet]: print the script's exit status: 1 if a node failed; else
    # 3 if a node said its run was touched (TOUCHED: a watchdog stepped a stage, a
    # controller joined a running one: it completed, but is no longer the run the offline
    # engine makes); else 0. Each TOUCHED and stalled line is a WARNING on stderr (unless
    # --quiet: a tool that reads the bag says it).
    local log line name touched=0
    for log in "$AFM_LOGS"/*.log; do
        [[ -f "$log" ]] || continue
        name="$(basename "$log" .log)"
        while IFS= read -r line; do
            [[ "$line" == *TOUCHED:* ]] && touched=1
            [[ "${1:-}" == --quiet ]] || echo "WARNING: $name: ${line#*]: }" >&2
        done < <(grep -h -e 'TOUCHED: ' -e ']: stalled: ' "$log" || true)
    done
    if (( AFM_FAILED )); then echo 1; elif (( touched )); then echo 3; else echo 0; fi
}

afm_setup() {
    AFM_LOGS="$(mktemp -d "${TMPDIR:-/tmp}/afm_launch.XXXXXX")"
    # Further Ctrl-C or SIGTERM during the stop are ignored, and no failing command may
    # end it half way (set +e): the stop must finish the bag.
    trap 'trap "" INT TERM; set +e; echo "interrupted: stopping the graph" >&2; afm_stop_all;
          (( RECORD )) && afm_keep_logs "$BAG"; afm_cleanup; exit 130' INT TERM
    trap 'afm_stop_all; afm_cleanup' EXIT
}

afm_cleanup() {
    [[ -n "$AFM_LOGS" && -d "$AFM_LOGS" ]] && rm -rf "$AFM_LOGS"
    AFM_LOGS=""
}

# -- options every launch script takes --------------------------------------------------
RECORD=1 BAG="" DURATION="4.0" TIMEOUT=180 PARAMS=""
AFM_COMMON_USAGE="  --bag DIR          bag folder to record into (must not exist)
  --no-record        run without the recorder (benchmarks)
  --duration T       simulated seconds to run (default 4.0)
  --params FILE      params file of the nodes
  --domain-id N      ROS_DOMAIN_ID (default: env AFM_DOMAIN_ID, an exported
                     ROS_DOMAIN_ID, else a private one in 1..101)
  --discovery D      localhost (default: this machine only) or subnet (the nodes of another
                     machine on the same subnet; docs/recording.md); env AFM_DISCOVERY_RANGE
  --timeout S        wall seconds each node may take to come up (default 180)"

afm_discovery() {
    # afm_discovery localhost|subnet: ROS_AUTOMATIC_DISCOVERY_RANGE for the nodes.
    case "$1" in
        localhost) AFM_DISCOVERY_RANGE=LOCALHOST ;;
        subnet) AFM_DISCOVERY_RANGE=SUBNET ;;
        *) echo "error: --discovery must be localhost or subnet, got '$1'" >&2; return 2 ;;
    esac
}

afm_common_option() {
    # Consume one common option; AFM_SHIFT = words used (0: not a common option).
    AFM_SHIFT=2
    case "$1" in
        --bag) BAG="${2:?--bag needs a folder}" ;;
        --no-record) RECORD=0; AFM_SHIFT=1 ;;
        --duration) DURATION="${2:?--duration needs seconds}" ;;
        --params) PARAMS="${2:?--params needs a file}" ;;
        --domain-id) AFM_DOMAIN_ID="${2:?--domain-id needs a number}" ;;
        --discovery) afm_discovery "${2:-}" || exit 2 ;;
        --timeout) TIMEOUT="${2:?--timeout needs seconds}" ;;
        *) AFM_SHIFT=0 ;;
    esac
}

afm_parse_options() {
    # afm_parse_options OWN_OPTION_FUNCTION ARGS...: the script's own options first
    # (its function sets AFM_SHIFT like afm_common_option), then the common ones.
    local own="$1"; shift
    while (( $# )); do
        case "$1" in -h|--help) usage; exit 0 ;; esac
        "$own" "$@"
        (( AFM_SHIFT )) || afm_common_option "$@"
        (( AFM_SHIFT )) || { echo "error: unknown argument '$1'" >&2; usage >&2; exit 2; }
        shift "$AFM_SHIFT"
    done
}

afm_check_common() {
    if (( RECORD )); then
        [[ -n "$BAG" ]] || { echo "error: --bag DIR (or --no-record) is required" >&2; return 2; }
        [[ ! -e "$BAG" ]] || { echo "error: bag $BAG exists already; choose a new folder" >&2; return 2; }
    fi
    [[ -f "$PARAMS" ]] || { echo "error: params file $PARAMS not found" >&2; return 2; }
    if ! [[ "$DURATION" =~ ^[0-9]*\.?[0-9]+([eE][-+]?[0-9]+)?$ ]] || ! awk "BEGIN{exit !($DURATION > 0)}"; then
        echo "error: --duration must be a positive number of seconds, got '$DURATION'" >&2; return 2
    fi
    [[ "$DURATION" == *.* || "$DURATION" == *[eE]* ]] || DURATION="$DURATION.0"
    [[ "$TIMEOUT" =~ ^[0-9]+$ ]] || { echo "error: --timeout must be whole seconds, got '$TIMEOUT'" >&2; return 2; }
    case "${AFM_DISCOVERY_RANGE:-LOCALHOST}" in LOCALHOST|SUBNET|OFF|SYSTEM_DEFAULT) ;;
        *) echo "error: AFM_DISCOVERY_RANGE must be LOCALHOST, SUBNET, OFF or SYSTEM_DEFAULT, got '$AFM_DISCOVERY_RANGE'" >&2; return 2 ;;
    esac
    afm_check_domain
}

afm_start_recorder() {
    # The recorder first, so it is subscribed before anything publishes.
    if (( RECORD )); then
        afm_start recorder "$BIN/recorder" --ros-args -p "output:=$BAG" ${AFM_RECORDER_ARGS:-}
        afm_wait_line recorder 'recorder ready' "$TIMEOUT"
    fi
}

afm_wait_recorder_sees() {
    # afm_wait_recorder_sees TOPIC...: the recorder has discovered a publisher on each.
    local topic
    (( RECORD )) || return 0
    for topic in "$@"; do afm_wait_line recorder "publishers on $topic\$" "$TIMEOUT"; done
}

afm_watch_until_ended() {
    # afm_watch_until_ended LOG PATTERN NAME...: wait until every node NAME has ended while
    # watching the others (one that stops fails the run); on a terminal (or with
    # AFM_PROGRESS=1) show LOG's last line matching PATTERN. Then stop the NAMEs.
    local log="$1" pattern="$2" name own line shown="" running watched
    shift 2
    while :; do
        running=0
        for name in "$@"; do kill -0 "$(afm_pid "$name")" 2>/dev/null && running=1; done
        (( running )) || break
        if [[ -t 2 || "${AFM_PROGRESS:-0}" == 1 ]]; then
            line="$(grep -h "$pattern" "$AFM_LOGS/$log.log" 2>/dev/null | tail -n 1 |
                    sed 's/.*\]: //' || true)"
            if [[ -n "$line" && "$line" != "$shown" ]]; then
                printf '\r%s' "$line" >&2
                shown="$line"
            fi
        fi
        for name in "${AFM_NAMES[@]}"; do
            watched=1
            for own in "$@"; do [[ "$name" == "$own" ]] && watched=0; done
            (( watched )) || continue
            if ! kill -0 "$(afm_pid "$name")" 2>/dev/null; then
                echo "error: $name stopped during the run; its log ends:" >&2
                tail -n 10 "$AFM_LOGS/$name.log" >&2
                AFM_FAILED=1
                break 2
            fi
        done
        sleep 0.2
    done
    [[ -n "$shown" ]] && printf '\n' >&2
    afm_stop "$@"
}

afm_run_until_stage_ends() {
    # Wait for stage_sim to end its run (its progress lines shown); then stop them all.
    echo "running ${DURATION} s of simulated time ..."
    afm_watch_until_ended stage_sim 'progress:' stage_sim
    afm_stop_all
    grep -h 'run complete' "$AFM_LOGS/stage_sim.log" | sed 's/.*\]: //' || true
    if (( RECORD )); then
        grep -h 'recorder closed' "$AFM_LOGS/recorder.log" | sed 's/.*\]: //' || true
        afm_keep_logs "$BAG"
    fi
}
