#!/usr/bin/env bash
# The README's first command: installs what the build needs beyond Rust
# (fontconfig and FreeType for PNG plots, via scripts/install-build-deps.sh;
# as root, or it names the packages to install), then runs the demo: the
# simulator rig feeding the whole pipeline, results in demo-data/wayside.db
# and on an embedded MQTT broker, a summary printed. Arguments are passed to
# `wayside-lab demo` (default: --data-dir demo-data).
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/install-build-deps.sh
if [ $# -eq 0 ]; then
    set -- --data-dir demo-data
fi
exec cargo run --locked -p wayside-lab -- demo "$@"
