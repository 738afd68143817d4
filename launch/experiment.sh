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
if [ -z "${PDC_BIN_DIR:-}" ]; then
    # shellcheck source=launch/env.sh
    source "$ROOT/launch/env.sh"
    (cd "$ROOT" && cargo build --release --quiet -p world -p arbiter -p agent -p launch) || {
        echo "experiment: build failed" >&2
        exit 1
    }
    export PDC_BIN_DIR=$ROOT/target/release
fi
exec "$PDC_BIN_DIR/pdc-experiment" --deploy "$ROOT/launch/deploy.sh" --runs-root "${PDC_RUNS_ROOT:-$ROOT/runs}" "$@"
