#!/usr/bin/env bash
# Evaluates a trained run: every agent loads its checkpoint and acts with the mean action
# (no sampling, no learning) over the same network model, in a deployment of its own.
#
#   launch/evaluate.sh RUN_DIR [--episodes M] [--checkpoint STEP] [--seed S] [--out DIR]
#
# Writes RUN_DIR/eval-STEP/ (or DIR): eval.csv (per episode: return with the priority
# penalty, control return, length, how it ended, the package's displacement and walkers
# fallen), trace.csv (instance 0's first episode: per step and agent a_p, the 3-bit
# level, whether it won a slot, whom it heard, its position; Multiwalker the package's
# and hulls' x), and the deployment's usual files. Exit: 0, 1 (a process failed), 2.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
[ $# -ge 1 ] || { echo "usage: launch/evaluate.sh RUN_DIR [--episodes M] [--checkpoint STEP] [--seed S] [--out DIR]" >&2; exit 2; }
RUN=$1
shift
# shellcheck source=launch/bins.sh
source "$ROOT/launch/bins.sh" evaluate
OUT=$("$PDC_BIN_DIR/deployctl" prepare-eval "$RUN" "$@") || exit 2
"$ROOT/launch/deploy.sh" "$OUT/config.toml" --out "$OUT" || exit $?
"$PDC_BIN_DIR/deployctl" eval-report "$OUT"
echo "evaluate: $OUT/eval.csv, $OUT/trace.csv" >&2
