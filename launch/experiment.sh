#!/usr/bin/env bash
# Runs an experiment: every config x seed of EXPERIMENT.toml, J deployments at a time.
#
#   launch/experiment.sh EXPERIMENT.toml [--jobs J] [--set key=value ...]
#   launch/experiment.sh EXPERIMENT.toml --list       each run's state
#   launch/experiment.sh EXPERIMENT.toml --slurm      write Slurm job-array scripts
#
# Runs go to runs/NAME/CONFIG-sSEED/; finished runs are skipped, interrupted ones resume
# from their checkpoints, so Ctrl-C (or kill -9) and a restart lose at most one
# checkpoint interval per run. Exit: 0 all finished, 1 a run failed, 2 bad experiment,
# 130 interrupted. PDC_BIN_DIR points it at prebuilt binaries.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
# shellcheck source=launch/bins.sh
source "$ROOT/launch/bins.sh" experiment
exec "$PDC_BIN_DIR/pdc-experiment" --deploy "$ROOT/launch/deploy.sh" --runs-root "${PDC_RUNS_ROOT:-$ROOT/runs}" "$@"
