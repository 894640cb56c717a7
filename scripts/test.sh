#!/usr/bin/env bash
# The test command (README, .ci/run): prepares the Python environment that the
# cross-language tests use, then runs every Rust test in the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."

# The system packages (OpenCV, clang, libusb, Chromium, npm, Mono), installed if missing.
bash scripts/prereqs.sh test

if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt ./camera

# The S3-compatible server the episode store's tests run against (crates.io; about three
# minutes to build once, then found in ~/.cargo/bin).
if ! command -v s3s-fs >/dev/null && [ ! -x "${CARGO_HOME:-$HOME/.cargo}/bin/s3s-fs" ]; then
  cargo install s3s-fs --version 0.14.1 --features binary --locked
fi

# playwright-core for the review page's test in Debian's Chromium (tests/e2e/review.rs).
(cd tests/browser && npm ci --no-audit --no-fund --silent)

.venv/bin/python -m unittest discover -s camera/tests
# The headset client's C# core under Mono: its tests (every golden fixture) and the
# headless headset that tests/e2e/unity_client.rs drives.
bash unity-client/build.sh test
# With Rerun (`--format rerun`), which the default build leaves out.
cargo test --workspace --locked --features rerun
# The review API's tests again on a PostgreSQL catalog (a throwaway cluster per test).
VRGPS_TEST_CATALOG=postgres cargo test --workspace --locked --features rerun --test review_api
