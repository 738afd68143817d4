#!/usr/bin/env bash
# Creates the venv that `physics = "box2d"` runs PettingZoo's own Multiwalker in
# (.venv-box2d: PettingZoo 1.25.0 and Box2D 2.3.10, the versions the project's
# reference figures of multiwalker_v9 were measured with; Box2D from its manylinux wheel, so no swig or
# compiler is needed), only if it is missing. Prints the interpreter to put in
# PDC_BOX2D_PYTHON.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV=$ROOT/.venv-box2d
if ! [ -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c "import importlib.metadata as m, sys; sys.exit(not (m.version('pettingzoo') == '1.25.0' and m.version('Box2D') == '2.3.10'))" 2>/dev/null; then
    PY=${PYTHON:-$(command -v python3.11 || command -v python3)}
    echo "setup-box2d: creating $VENV with pettingzoo==1.25.0 Box2D==2.3.10" >&2
    "$PY" -m venv "$VENV"
    "$VENV/bin/pip" install --quiet "pettingzoo==1.25.0" "Box2D==2.3.10" "pygame>=2.3" >&2
fi
echo "$VENV/bin/python"
