#!/usr/bin/env bash
# The README's first command: installs what building needs (scripts/prereqs.sh), then runs
# the server on the embedded defaults with a simulated rig playing two takes into it.
# Arguments go to `vrgps demo` (for example `--exit`, `--takes 3`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/prereqs.sh build
exec cargo run --release --locked -- demo "$@"
