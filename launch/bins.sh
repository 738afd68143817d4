# Sourced by the launcher scripts: unless PDC_BIN_DIR names prebuilt binaries, builds
# them (release; the libtorch venv via env.sh) and exports PDC_BIN_DIR. $1 names the
# caller in the error message.
if [ -z "${PDC_BIN_DIR:-}" ]; then
    _pdc_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
    # shellcheck source=launch/env.sh
    source "$_pdc_root/launch/env.sh"
    (cd "$_pdc_root" && cargo build --release --quiet -p world -p arbiter -p agent -p launch -p plots -p gateway) || {
        echo "${1:-launch}: build failed" >&2
        exit 1
    }
    export PDC_BIN_DIR=$_pdc_root/target/release
fi
# physics = "box2d": the interpreter of launch/setup-box2d.sh's venv, where it exists and
# PDC_BOX2D_PYTHON names no other.
if [ -z "${PDC_BOX2D_PYTHON:-}" ]; then
    _pdc_box2d="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/.venv-box2d/bin/python"
    # An if, not `[ … ] && export`: as the sourced file's last command a failed test
    # would be its status, and would end a `set -e` caller without a word.
    if [ -x "$_pdc_box2d" ]; then
        export PDC_BOX2D_PYTHON=$_pdc_box2d
    fi
fi
