#!/usr/bin/env bash
# Reproduces the paper's results from one command: trains the Figure 4 grid (four
# settings x priority and round-robin x seeds 1-3), evaluates every run's final
# checkpoint, and writes results/NAME/: Figure 4 (both quantities), Figure 5 and the
# animation of a trained Multiwalker episode, the bandwidth table, the evaluations,
# finals.csv (per run) and paired.csv (per setting: priority - round-robin, 95 %).
#
#   launch/reproduce.sh [--budget short|full] [--jobs J]
#   launch/reproduce.sh --budget full --slurm     write Slurm scripts and submit.sh
#   launch/reproduce.sh --budget full --report    evaluate and draw only (after Slurm)
#   launch/reproduce.sh --experiment FILE         the same for another grid of yours
#                                                 (its `name` names the folders)
#   --episodes K: evaluation episodes per run (default 28)
#
# short: 1 M env steps per run (launch/experiments/figure4-short.toml), full: the
# paper's 10 M (figure4.toml). Everything resumes: rerun the same command after any
# interruption and finished runs and evaluations are skipped, interrupted runs resume
# from their checkpoints. Drawn midway (--report while runs are under way), the tables
# hold the finished runs only. Exit: 0, 1 (a run or evaluation failed, or a run has not
# finished), 2 (bad arguments), 130 (interrupted).
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
usage="usage: launch/reproduce.sh [--budget short|full | --experiment FILE] [--jobs J] [--episodes K] [--slurm | --report]"
BUDGET=short
EXP=
EPISODES=28
MODE=local
JOBS=()
while [ $# -gt 0 ]; do
    case $1 in
        --budget) [ $# -ge 2 ] || { echo "$usage" >&2; exit 2; }; BUDGET=$2; shift 2 ;;
        --jobs) [ $# -ge 2 ] || { echo "$usage" >&2; exit 2; }; JOBS=(--jobs "$2"); shift 2 ;;
        --experiment) [ $# -ge 2 ] || { echo "$usage" >&2; exit 2; }; EXP=$2; shift 2 ;;
        --episodes) [ $# -ge 2 ] || { echo "$usage" >&2; exit 2; }; EPISODES=$2; shift 2 ;;
        --slurm) MODE=slurm; shift ;;
        --report) MODE=report; shift ;;
        -h|--help) echo "$usage"; exit 0 ;;
        *) echo "reproduce: unknown argument '$1'" >&2; echo "$usage" >&2; exit 2 ;;
    esac
done
[[ $EPISODES =~ ^[1-9][0-9]*$ ]] || { echo "reproduce: --episodes must be a positive whole number, not '$EPISODES'" >&2; exit 2; }
if [ -n "$EXP" ]; then
    [ -f "$EXP" ] || { echo "reproduce: no experiment file $EXP" >&2; exit 2; }
    EXP=$(cd "$(dirname "$EXP")" && pwd)/$(basename "$EXP")
    NAME=$(sed -n 's/^name *= *"\([A-Za-z0-9._-]*\)".*/\1/p' "$EXP" | head -1)
    [ -n "$NAME" ] || { echo "reproduce: $EXP has no name = \"...\" line" >&2; exit 2; }
else
    case $BUDGET in
        short) NAME=figure4-short ;;
        full) NAME=figure4 ;;
        *) echo "reproduce: --budget must be short or full, not '$BUDGET'" >&2; exit 2 ;;
    esac
    EXP=$ROOT/launch/experiments/$NAME.toml
fi
RUNS=${PDC_RUNS_ROOT:-$ROOT/runs}/$NAME
RESULTS=${PDC_RESULTS:-$ROOT/results}/$NAME
echo "reproduce: $NAME: runs in $RUNS (PDC_RUNS_ROOT), results in $RESULTS (PDC_RESULTS)" >&2
# shellcheck source=launch/bins.sh
source "$ROOT/launch/bins.sh" reproduce
export PDC_BIN_DIR

if [ "$MODE" = slurm ]; then
    # The job arrays, and submit.sh that submits them and then the report (evaluation
    # and figures) once every task finished.
    report="cd '$ROOT' && PDC_RUNS_ROOT='${PDC_RUNS_ROOT:-$ROOT/runs}' PDC_RESULTS='${PDC_RESULTS:-$ROOT/results}' launch/reproduce.sh --experiment '$EXP' --episodes $EPISODES --report"
    "$ROOT/launch/experiment.sh" "$EXP" --slurm --then "$report"
    echo "reproduce: submit with $RUNS/submit.sh (the report job runs once every array task finished)" >&2
    exit 0
fi

if [ "$MODE" = local ]; then
    status=0
    "$ROOT/launch/experiment.sh" "$EXP" "${JOBS[@]}" || status=$?
    [ "$status" -eq 0 ] || { echo "reproduce: the experiment stopped (exit $status); rerun to resume" >&2; exit "$status"; }
fi

# Every finished run's final checkpoint, evaluated once (an evaluation that did not
# finish leaves no eval.csv and is redone). Finished runs of other experiment files of
# the same name (seeds 4-5 added to a setting) share the folder and count as its own.
failed=0
finished=$("$ROOT/launch/experiment.sh" "$EXP" --finished)
for run in "$RUNS"/*-s*/; do
    run=${run%/}
    [ -f "$run/config.toml" ] || continue
    if ! grep -qxF "$run" <<<"$finished"; then
        echo "reproduce: $run has not finished; not evaluated, not in the finals" >&2
        failed=1
        continue
    fi
    if compgen -G "$run/eval-*/eval.csv" >/dev/null; then
        continue
    fi
    echo "reproduce: evaluating $run" >&2
    "$ROOT/launch/evaluate.sh" "$run" --episodes "$EPISODES" >>"$RUNS/evaluate.log" 2>&1 || {
        echo "reproduce: evaluation of $run failed (log: $RUNS/evaluate.log)" >&2
        failed=1
    }
done

mkdir -p "$RESULTS"
plots=$PDC_BIN_DIR/pdc-plots
# Runs drawn or tabled earlier into $RESULTS whose folders are gone (another machine,
# a runs root that did not survive) are kept from its committed files.
keep_curves=() keep_finals=()
[ -f "$RESULTS/figure4-seeds.csv" ] && keep_curves=(--keep "$RESULTS")
[ -f "$RESULTS/finals.csv" ] && keep_finals=(--keep "$RESULTS/finals.csv")
"$plots" figure4 "$RUNS" --out "$RESULTS" --name figure4 "${keep_curves[@]}"
# Per finished run its finals (paper's quantity, returns, evaluation, bits per round)
# and per setting the same-seed differences priority - round-robin with their 95 %
# interval; the bandwidth table from those finals. A run still under way is left out
# (its last tenth is not that of the budget; figure 4 leaves it out the same way once
# its setting has a finished run), so that a grid drawn midway tables only what ended.
"$plots" finals "$RUNS" --out "$RESULTS" --finished-only "${keep_finals[@]}" >"$RESULTS/paired.txt"
"$plots" bandwidth "$RUNS" --out "$RESULTS" --keep "$RESULTS/finals.csv"
for setting in multiwalker-3 multiwalker-6; do
    run=$RUNS/$setting-priority-s1
    eval_dir=$(compgen -G "$run/eval-*/eval.csv" | head -1 || true)
    [ -n "$eval_dir" ] || continue
    eval_dir=$(dirname "$eval_dir")
    "$plots" figure5 "$eval_dir/trace.csv" --out "$RESULTS" --name "figure5-$setting"
    "$plots" animation "$eval_dir" --out "$RESULTS" --name "animation-$setting" --width 400 --every 3
done
# The evaluations themselves, one CSV per run, beside the figures.
for e in "$RUNS"/*-s*/eval-*/eval.csv; do
    [ -f "$e" ] || continue
    run=$(basename "$(dirname "$(dirname "$e")")")
    cp "$e" "$RESULTS/eval-$run.csv"
done
echo "reproduce: results in $RESULTS" >&2
exit "$failed"
