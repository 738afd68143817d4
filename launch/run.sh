#!/usr/bin/env bash
# The main job: builds what is missing, then runs one deployment on the embedded default
# config (launch/configs/default.toml) and prints where its outputs are.
#
#   launch/run.sh [CONFIG] [--out DIR] [--set key=value ...]
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
# shellcheck source=launch/env.sh
source launch/env.sh # the libtorch venv (created once) for tch's build
command -v cargo >/dev/null || { echo "run.sh: cargo not found: install Rust (https://rustup.rs)" >&2; exit 1; }
CONFIG=launch/configs/default.toml
if [ $# -gt 0 ] && [ "${1#--}" = "$1" ]; then CONFIG=$1; shift; fi
# Only what a deployment on one machine needs (the gateway, plots and benches are built
# when first asked for: launch/deploy.sh and launch/test.sh build everything), unless
# PDC_BIN_DIR names prebuilt binaries.
if [ -z "${PDC_BIN_DIR:-}" ]; then
    cargo build --release --quiet -p world -p arbiter -p agent -p launch \
        --bin world --bin arbiter --bin agent --bin deployctl --bin pdc-curves
    PDC_BIN_DIR=$ROOT/target/release
fi
# The run folder: --out DIR where given (it stays among the arguments), else the
# supervisor's default for CONFIG.
OUT=
for ((i = 1; i <= $#; i++)); do [ "${!i}" = "--out" ] && j=$((i + 1)) && OUT=${!j}; done
if [ -z "$OUT" ]; then
    OUT=$(PDC_ROOT=$ROOT "$PDC_BIN_DIR/deployctl" default-out "$CONFIG")
    set -- --out "$OUT" "$@"
fi
PDC_BIN_DIR=$PDC_BIN_DIR launch/deploy.sh "$CONFIG" "$@"
echo
echo "== world";   cat "$OUT/world_summary.toml"
echo "== arbiter"; cat "$OUT/arbiter_summary.toml"
if [ -f "$OUT/metrics-agent-0.csv" ]; then
    echo "== learning (agent 0: mean episode return per tenth of the run)"
    "$PDC_BIN_DIR/pdc-curves" "$OUT"
fi
echo "== outputs in $OUT: config.toml, episodes.csv, arbiter.csv, metrics-agent-*.csv (the learning curve: mean_return per update), checkpoints/, *_summary.toml, logs/"
