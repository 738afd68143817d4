# Sourced by the launcher scripts: makes sure the libtorch venv exists (launch/setup.sh)
# and puts it where tch's build (torch-sys, LIBTORCH_USE_PYTORCH) looks for it.
# Binaries carry a RUNPATH to libtorch, so running them needs none of this.
PDC_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
PDC_VENV=$("$PDC_ROOT/launch/setup.sh")
export PATH="$PDC_VENV/bin:$PATH"
export VIRTUAL_ENV="$PDC_VENV"
export LIBTORCH_USE_PYTORCH=1
