#!/usr/bin/env bash
# The whole test suite, as CI runs it (.ci/run calls this script).
# Needs the Rust toolchain; SQLite is bundled and the MQTT broker used by most
# tests is embedded (rumqttd). PostgreSQL and mosquitto, which the depot's
# tests run for real, come from scripts/install-test-services.sh. The vcan rig installs QEMU, a Debian kernel,
# can-utils and virtme-ng itself (scripts/install-vcan-deps.sh, as root);
# fontconfig, FreeType and fonts for `wayside plot`'s PNG output come from
# scripts/install-build-deps.sh (a no-op where they are installed); pyarrow
# (for the waveform files, read as an analyst would) goes into target/pyenv.
set -euo pipefail
cd "$(dirname "$0")/.."

start=$(date +%s)
# Runs a phase under a time limit: past it, the phase's processes still
# running are named and killed, so a hang fails the run within CI's time
# and says where it was.
within() {
    local limit=$1
    shift
    setsid "$@" &
    local pid=$!
    # Past the limit, or when this script is stopped: everything in the
    # phase's session goes (GNU timeout, as the rig uses for QEMU, puts its
    # child in a group of its own, so the group alone is not enough).
    setsid bash -c 'sleep "$1"
        if kill -0 "$2" 2>/dev/null; then
            echo "== still running after $1 s: $3; its processes:"
            ps -s "$2" -o pid,etime,args || true
            pkill -KILL -s "$2" || true
        fi' watchdog "$limit" "$pid" "$*" &
    local dog=$!
    trap 'pkill -KILL -s "$pid"; pkill -s "$dog"; exit 143' INT TERM
    local rc=0
    wait "$pid" || rc=$?
    trap - INT TERM
    pkill -s "$dog" 2>/dev/null || true
    return "$rc"
}
./scripts/install-build-deps.sh
./scripts/install-test-services.sh
echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy -D warnings"
cargo clippy --workspace --all-targets --locked -- -D warnings
echo "== cargo doc"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --locked
echo "== Python with pyarrow (the waveform files are read as an analyst would)"
if ! target/pyenv/bin/python -c "import pyarrow" 2>/dev/null; then
    python3 -m venv target/pyenv
    target/pyenv/bin/pip install --quiet --disable-pip-version-check "pyarrow==26.0.1"
fi
export WAYSIDE_TEST_PYTHON="$PWD/target/pyenv/bin/python"
echo "== cargo test (profile ci: optimised, with overflow checks and debug assertions)"
# One optimised build serves the tests and the vcan rig (Cargo.toml, [profile.ci]).
within 3000 cargo test --workspace --locked --profile ci
echo "== delivery and depot tests against mosquitto"
WAYSIDE_TEST_MOSQUITTO=/usr/sbin/mosquitto within 900 cargo test --locked --profile ci --test tests -- delivery:: depot::
echo "== vcan rig (real SocketCAN in a QEMU guest)"
within 1500 ./scripts/vcan-rig.sh
echo "== test suite took $(( $(date +%s) - start )) s"
