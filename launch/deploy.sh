#!/usr/bin/env bash
# Starts one deployment: world, arbiter and N agents, each its own process, under the
# supervisor `deployctl run` (launch/src/supervisor.rs).
#
#   launch/deploy.sh CONFIG [--out DIR] [--set key=value ...]
#   launch/deploy.sh --resume DIR      continue the run in DIR from its last checkpoint
#   launch/deploy.sh CONFIG --host NAME [--out DIR] [--set ...]
#                                      a config with [hosts]: start host NAME's share of
#                                      the deployment and its gateway (run it on each host)
#
# Logs go to DIR/logs/<process>.log; DIR/processes.csv records each process's exit
# code. If any process fails, the others get PDC_GRACE_S seconds (default 3) to notice
# and exit on their own (each names the peer it lost), then the rest are stopped.
# With supervise.restarts = K in the config, a failure instead stops the rest and
# restarts the deployment from the last common checkpoint, up to K times (each logged to
# stderr and DIR/restarts.csv with its cause and the steps lost).
# Ctrl-C or SIGTERM stops everything (exit 130); if the supervisor itself is killed,
# every process gets SIGTERM from the kernel and stops. Nothing is left running and no
# shared memory is left behind. Unless PDC_BIN_DIR names prebuilt binaries, they are
# built first (release).
# Exit status: 0 all processes succeeded; 1 a process failed; 2 bad arguments or
# config, or the run folder is in use; 130 interrupted.
set -uo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
case ${1:-} in
"" | -h | --help)
    echo "usage: launch/deploy.sh CONFIG [--out DIR] [--set key=value ...] [--host NAME] | --resume DIR" >&2
    exit 2
    ;;
esac
# shellcheck source=launch/bins.sh
source "$ROOT/launch/bins.sh" deploy
export PDC_ROOT=$ROOT
exec "${PDC_BIN_DIR:-$ROOT/target/release}/deployctl" run "$@"
