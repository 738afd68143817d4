#!/usr/bin/env bash
# The whole test suite: format and lint checks, unit and property tests, and the
# integration tests that start real deployments. Installs what is missing itself.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
# shellcheck source=launch/env.sh
source launch/env.sh # the libtorch venv (created once) for tch's build
command -v cargo >/dev/null || { echo "test.sh: cargo not found: install Rust (https://rustup.rs)" >&2; exit 1; }
rustup component list --installed 2>/dev/null | grep -q rustfmt || rustup component add rustfmt clippy 2>/dev/null || true

echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy -D warnings"
cargo clippy --release --workspace --all-targets --quiet -- -D warnings
echo "== build binaries (release)"
cargo build --release --workspace --bins --quiet
# The two-namespace test needs ip(8) (Debian's iproute2) when run as root.
if [ "$(id -u)" = 0 ] && ! command -v ip >/dev/null && command -v apt-get >/dev/null; then
    echo "== installing iproute2 (the network-namespace test)"
    (apt-get install -y -qq iproute2 >/dev/null 2>&1 || { apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq iproute2 >/dev/null 2>&1; }) ||
        echo "test.sh: could not install iproute2; the network-namespace test will fail" >&2
fi
# pdc-plots draws its text in DejaVu Sans (Debian's fonts-dejavu-core).
if [ -z "${PDC_FONT:-}" ] && [ ! -e /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ] && command -v apt-get >/dev/null; then
    echo "== installing fonts-dejavu-core (pdc-plots' figures)"
    (apt-get install -y -qq fonts-dejavu-core >/dev/null 2>&1 || { apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq fonts-dejavu-core >/dev/null 2>&1; }) ||
        echo "test.sh: could not install fonts-dejavu-core; figure tests check the error message only" >&2
fi
echo "== PettingZoo's Box2D Multiwalker (physics = \"box2d\"), for its tests"
PDC_BOX2D_PYTHON=$(launch/setup-box2d.sh)
export PDC_BOX2D_PYTHON
echo "== tests"
PDC_BIN_DIR="$ROOT/target/release" cargo test --release --workspace
