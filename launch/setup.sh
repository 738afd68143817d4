#!/usr/bin/env bash
# Creates the project-local Python venv holding libtorch (torch==2.13.0 from PyPI, the
# version tch 0.26 expects), only if it is missing. Prints the venv path.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV=$ROOT/.venv
TORCH_VERSION=2.13.0
IOX_VERSION=0.10.0 # iceoryx2's Python client, for launch/observe.py
has_iceoryx2() { "$VENV/bin/python" -c "import importlib.metadata as m, sys; sys.exit(m.version('iceoryx2') != '$IOX_VERSION')" 2>/dev/null; }
if [ -x "$VENV/bin/python" ] && "$VENV/bin/python" -c "import torch, sys; sys.exit(torch.__version__.split('+')[0] != '$TORCH_VERSION')" 2>/dev/null; then
    if ! has_iceoryx2; then
        echo "setup: installing iceoryx2==$IOX_VERSION into $VENV" >&2
        "$VENV/bin/pip" install --quiet "iceoryx2==$IOX_VERSION" >&2
    fi
    echo "$VENV"
    exit 0
fi
PY=${PYTHON:-$(command -v python3.11 || command -v python3)}
echo "setup: creating $VENV with torch==$TORCH_VERSION (a few GB, a few minutes)" >&2
"$PY" -m venv "$VENV"
"$VENV/bin/pip" install --quiet --upgrade pip >&2
"$VENV/bin/pip" install --quiet "torch==$TORCH_VERSION" "iceoryx2==$IOX_VERSION" >&2
"$VENV/bin/python" -W ignore -c "import torch; print('setup: torch', torch.__version__, 'cuda' if torch.cuda.is_available() else 'cpu', file=__import__('sys').stderr)"
echo "$VENV"
