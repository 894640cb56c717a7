#!/usr/bin/env bash
# The system packages the README's two commands need, installed when they are missing.
#
#   bash scripts/prereqs.sh build   what building vrgps needs (OpenCV 4 and clang for the
#                                   opencv crate)
#   bash scripts/prereqs.sh test    that, and what the tests need (python3-venv, libusb for
#                                   pyrealsense2, Chromium and npm for the review page's
#                                   browser test, Mono for the headset client's C# core,
#                                   iproute2 and tcpdump for the multi-host transport test,
#                                   PostgreSQL for the catalog's tests on that engine)
#
# Debian's packages, installed with apt-get as root (or through sudo without a password).
# Where it cannot install, it prints the exact command to run and exits 1. With
# VRGPS_PREREQS_DRY_RUN=1 it only prints what it would install.
set -euo pipefail
what="${1:-test}"

missing=()
need() { missing+=("$@"); }

command -v cargo >/dev/null || {
  echo "prereqs: no cargo: install Rust (https://rustup.rs), then run this again" >&2
  exit 1
}
# vrgps-segment links OpenCV (Debian's 4.6) through the opencv crate, which needs clang.
pkg-config --exists opencv4 2>/dev/null || need pkg-config libopencv-dev
command -v clang >/dev/null || need clang
ls /usr/lib/llvm-*/lib/libclang.so* >/dev/null 2>&1 || need libclang-dev
if [ "$what" = test ]; then
  python3 -c 'import venv, ensurepip' 2>/dev/null || need python3-venv
  # pyrealsense2 (the camera node) loads libusb.
  # (grep reads it all: with -q, ldconfig's SIGPIPE would fail the pipe under pipefail.)
  ldconfig -p 2>/dev/null | grep 'libusb-1.0.so.0' >/dev/null || need libusb-1.0-0
  # The review page's browser test: Debian's Chromium, driven by playwright-core from npm;
  # nothing downloads a browser.
  [ -x /usr/bin/chromium ] || need chromium
  command -v npm >/dev/null || need nodejs npm
  # The headset client's C# core: Mono's compiler and runtime (unity-client/build.sh).
  command -v mcs >/dev/null || need mono-mcs mono-devel
  command -v mono >/dev/null || need mono-runtime
  # The multi-host transport test: network namespaces (iproute2) and a capture (tcpdump).
  command -v ip >/dev/null || need iproute2
  command -v tcpdump >/dev/null || need tcpdump
  # The catalog's tests on PostgreSQL start throwaway clusters of Debian's server.
  ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || need postgresql
elif [ "$what" != build ]; then
  echo "usage: bash scripts/prereqs.sh [build|test]" >&2
  exit 2
fi

[ ${#missing[@]} -eq 0 ] && exit 0
command="apt-get install -y --no-install-recommends ${missing[*]}"
if [ "${VRGPS_PREREQS_DRY_RUN:-}" = 1 ]; then
  echo "prereqs: would run: $command"
  exit 0
fi
if [ "$(id -u)" = 0 ]; then
  apt-get update && $command
elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then
  sudo apt-get update && sudo $command
else
  echo "prereqs: missing ${missing[*]}; install them with:" >&2
  echo "  sudo apt-get update && sudo $command" >&2
  exit 1
fi
