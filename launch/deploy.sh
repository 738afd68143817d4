#!/usr/bin/env bash
# Starts one deployment: world, arbiter and N agents, each its own process.
#
#   launch/deploy.sh CONFIG [--out DIR] [--set key=value ...]
#   launch/deploy.sh --resume DIR      continue the run in DIR from its last checkpoint
#
# Logs go to DIR/logs/<process>.log; DIR/processes.csv records each process's exit
# code. If any process fails, the others get PDC_GRACE_S seconds (default 3) to notice
# and exit on their own (each names the peer it lost), then the rest are stopped.
# With supervise.restarts = K in the config, a failure instead stops the rest and
# restarts the deployment from the last common checkpoint, up to K times (each logged to
# stderr and DIR/restarts.csv with its cause and the steps lost).
# Ctrl-C stops everything. Nothing is left running and no shared memory is left behind.
# Exit status: 0 all processes succeeded; 1 a process failed; 2 bad arguments or
# config; 130 interrupted.
set -uo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
usage() {
    echo "usage: launch/deploy.sh CONFIG [--out DIR] [--set key=value ...]" >&2
    exit 2
}
[ $# -ge 1 ] || usage
case $1 in -h | --help) usage ;; esac
OUT=""
SETS=()
RESUME=""
if [ "$1" = "--resume" ]; then
    [ $# -ge 2 ] || usage
    OUT=$2
    RESUME=1
    CONFIG=$OUT/config.toml
    shift 2
else
    CONFIG=$1
    shift
fi
while [ $# -gt 0 ]; do
    case $1 in
    --out) [ $# -ge 2 ] || usage; OUT=$2; shift 2 ;;
    --out=*) OUT=${1#--out=}; shift ;;
    --set) [ $# -ge 2 ] || usage; SETS+=(--set "$2"); shift 2 ;;
    --set=*) SETS+=(--set "${1#--set=}"); shift ;;
    *) echo "deploy: unknown argument: $1" >&2; usage ;;
    esac
done
[ -f "$CONFIG" ] || { echo "deploy: config file not found: $CONFIG" >&2; exit 2; }
OUT=${OUT:-$ROOT/runs/$(basename "$CONFIG" .toml)-$(date +%Y%m%d-%H%M%S)}
GRACE=${PDC_GRACE_S:-3}

# shellcheck source=launch/bins.sh
source "$ROOT/launch/bins.sh" deploy
BIN=${PDC_BIN_DIR:-$ROOT/target/release}

# One deployment per run folder: hold an exclusive lock on it for the deployment's whole
# life (the processes inherit it, so it also outlives a killed deploy.sh until they end),
# taken before any file of the folder is touched.
mkdir -p "$OUT" || exit 2
exec 9<>"$OUT/.deploy.lock"
if ! flock -n 9; then
    echo "deploy: run folder $OUT in use by pid $(cat "$OUT/.deploy.lock" 2>/dev/null || echo '?')" >&2
    exit 2
fi
echo $$ >"$OUT/.deploy.lock"

RESUME_ARGS=()
if [ -n "$RESUME" ]; then
    [ ${#SETS[@]} -eq 0 ] || { echo "deploy: --resume takes no --set: the run continues with its own config" >&2; exit 2; }
    N=$(sed -n 's/^n_agents = \([0-9]*\)$/\1/p' "$CONFIG")
    STEP=$("$BIN/deployctl" resume-step --run-dir "$OUT") || exit 2
    RESUME_ARGS=(--resume-step "$STEP")
    echo "deploy: resuming $OUT from step $STEP" >&2
else
    N=$("$BIN/deployctl" prepare "$CONFIG" --out "$OUT" "${SETS[@]}") || exit 2
fi
OUT=$(cd "$OUT" && pwd)
"$BIN/deployctl" clean --run-dir "$OUT" || exit 1 # a crashed earlier run in this folder
IOX_CONFIG=$("$BIN/deployctl" iox-config --run-dir "$OUT") || exit 7
: >"$OUT/pids"
echo "name,pid,exit_code,ended_unix_ms" >"$OUT/processes.csv"
mkdir -p "$OUT/logs"
RESTARTS=$(sed -n '/^\[supervise\]/,/^\[/s/^restarts = \([0-9]*\)$/\1/p' "$OUT/config.toml")
RESTARTS=${RESTARTS:-0}

declare -A NAME_OF=()
start() {
    local name=$1
    shift
    "$@" >>"$OUT/logs/$name.log" 2>&1 &
    NAME_OF[$!]=$name
    echo "$name $!" >>"$OUT/pids"
}

# Starts world, arbiter and the N agents (from RESUME_ARGS' step, if any); each log gets
# a marker line first, so that a restart reads only this attempt's exit records.
start_processes() {
    local name
    for name in world arbiter $(seq -f "agent-%g" 0 $((N - 1))); do
        echo "deploy: attempt $1 $(date -u +%Y-%m-%dT%H:%M:%SZ)" >>"$OUT/logs/$name.log"
    done
    start world "$BIN/world" --run-dir "$OUT" "${RESUME_ARGS[@]}"
    start arbiter "$BIN/arbiter" --run-dir "$OUT" "${RESUME_ARGS[@]}"
    for ((i = 0; i < N; i++)); do
        start "agent-$i" "$BIN/agent" --run-dir "$OUT" --id "$i" "${RESUME_ARGS[@]}"
    done
    echo "deploy: $((N + 2)) processes started, outputs in $OUT" >&2
}
start_processes 1
echo "deploy: observers attach with the iceoryx2 config $IOX_CONFIG (launch/observe.py $OUT)" >&2
# Progress of a learning run: agent 0 logs a line per update; show the newest every 5 s.
show_progress() {
    local last="" line
    while sleep 5; do
        line=$(grep -a -o "progress: .*" "$OUT/logs/agent-0.log" 2>/dev/null | tail -n 1)
        [ -n "$line" ] && [ "$line" != "$last" ] && echo "deploy: $line" >&2
        last=$line
    done
}
show_progress &
PROGRESS=$!

# Stops every process still running: TERM, then KILL after 5 s.
stop_all() {
    local pids=("${!NAME_OF[@]}")
    [ ${#pids[@]} -gt 0 ] || return 0
    kill -TERM "${pids[@]}" 2>/dev/null
    for _ in $(seq 50); do
        local alive=0
        for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null && alive=1; done
        [ $alive -eq 0 ] && return 0
        sleep 0.1
    done
    kill -KILL "${pids[@]}" 2>/dev/null
}

interrupted=0
trap 'interrupted=1' INT TERM
failed=()
watchdog=""
attempt=1
while :; do
while [ ${#NAME_OF[@]} -gt 0 ]; do
    pid=""
    wait -n -p pid "${!NAME_OF[@]}"
    rc=$?
    # A trapped signal interrupts wait and leaves pid unset (set -u: use a default).
    if [ -z "${pid:-}" ]; then
        if [ $interrupted -eq 1 ]; then
            echo "deploy: interrupted, stopping all processes" >&2
            stop_all
            for p in "${!NAME_OF[@]}"; do wait "$p" 2>/dev/null; done
            NAME_OF=()
        else
            # wait -n returned no pid without a signal: children that ended together, whose
            # statuses bash already holds. Collect them one by one so as not to spin.
            for p in "${!NAME_OF[@]}"; do
                if ! kill -0 "$p" 2>/dev/null; then
                    wait "$p"
                    prc=$?
                    echo "${NAME_OF[$p]},$p,$prc,$(date +%s%3N)" >>"$OUT/processes.csv"
                    if [ "$prc" -ne 0 ]; then
                        echo "deploy: ${NAME_OF[$p]} (pid $p) failed with exit code $prc" >&2
                        failed+=("${NAME_OF[$p]}")
                    fi
                    unset "NAME_OF[$p]"
                fi
            done
            sleep 0.1
        fi
        continue
    fi
    name=${NAME_OF[$pid]}
    unset "NAME_OF[$pid]"
    echo "$name,$pid,$rc,$(date +%s%3N)" >>"$OUT/processes.csv"
    if [ "$rc" -ne 0 ]; then
        if [ "$rc" -gt 128 ]; then
            echo "deploy: $name (pid $pid) was killed by signal $((rc - 128))" >&2
        else
            echo "deploy: $name (pid $pid) failed with exit code $rc: $(tail -n 1 "$OUT/logs/$name.log" 2>/dev/null)" >&2
        fi
        failed+=("$name")
        if [ -z "$watchdog" ] && [ ${#NAME_OF[@]} -gt 0 ]; then
            # The others should notice within their liveness poll; stop whoever does not.
            (sleep "$GRACE" && kill -TERM "${!NAME_OF[@]}" 2>/dev/null && sleep 5 && kill -KILL "${!NAME_OF[@]}" 2>/dev/null) &
            watchdog=$!
        fi
    fi
done
[ -n "$watchdog" ] && kill "$watchdog" 2>/dev/null && wait "$watchdog" 2>/dev/null
watchdog=""
# Supervised restart (supervise.restarts): after a failure, everything has stopped;
# clean the deployment's iceoryx2 resources and start it again from the last step at
# which every process checkpointed (the resumed run is bit-identical to an
# uninterrupted one). Each restart is logged with its cause and the steps lost.
[ $interrupted -eq 0 ] && [ ${#failed[@]} -gt 0 ] && [ $((attempt - 1)) -lt "$RESTARTS" ] || break
"$BIN/deployctl" clean --run-dir "$OUT" --force
# The step the failure came at: the largest "at step S" of this attempt's exit records.
failed_at=$(for f in "$OUT"/logs/*.log; do awk '/^deploy: attempt /{s=""} /ERROR/ && match($0, /at step [0-9]+/){s=substr($0, RSTART + 8, RLENGTH - 8)} END{if (s != "") print s}' "$f"; done | sort -n | tail -n 1)
if STEP=$("$BIN/deployctl" resume-step --run-dir "$OUT" 2>/dev/null); then
    RESUME_ARGS=(--resume-step "$STEP")
else
    STEP=0
    RESUME_ARGS=()
fi
lost=$([ -n "$failed_at" ] && echo $((failed_at - STEP)) || echo "?")
cause="${failed[0]} $(grep "^${failed[0]}," "$OUT/processes.csv" | tail -n 1 | cut -d, -f3 | sed 's/^/exit code /')"
[ -f "$OUT/restarts.csv" ] || echo "restart,cause,failed_at_step,resumed_from_step,steps_lost,unix_ms" >"$OUT/restarts.csv"
echo "$attempt,$cause,${failed_at:-},$STEP,$lost,$(date +%s%3N)" >>"$OUT/restarts.csv"
echo "deploy: restart $attempt/$RESTARTS after $cause (failed: ${failed[*]}): resuming from step $STEP, $lost step(s) lost" >&2
failed=()
attempt=$((attempt + 1))
start_processes "$attempt"
done
kill "$PROGRESS" 2>/dev/null; wait "$PROGRESS" 2>/dev/null

"$BIN/deployctl" clean --run-dir "$OUT" --force

if [ $interrupted -eq 1 ]; then
    echo "deploy: interrupted; outputs so far in $OUT" >&2
    exit 130
fi
if [ ${#failed[@]} -gt 0 ]; then
    echo "deploy: FAILED: ${failed[*]} (first: ${failed[0]}); logs in $OUT/logs" >&2
    exit 1
fi
echo "deploy: all $((N + 2)) processes finished; outputs in $OUT" >&2
exit 0
