#!/usr/bin/env bash
# Installs what a fresh machine lacks for hoverguard; does nothing when all is there.
# --bench also installs what the benchmarks compare against (cyclictest).
set -euo pipefail

need=()
# plots are drawn with a TrueType font
if ! ls /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf >/dev/null 2>&1 && [ -z "${HOVERGUARD_FONT:-}" ]; then
  need+=(fonts-dejavu-core)
fi

# the latency benchmark compares against cyclictest (Debian's rt-tests)
if [ "${1:-}" = "--bench" ] && ! command -v cyclictest >/dev/null; then
  need+=(rt-tests)
fi

if [ ${#need[@]} -gt 0 ]; then
  echo "setup: installing ${need[*]}" >&2
  sudo=""
  [ "$(id -u)" -ne 0 ] && sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${need[@]}"
fi

command -v cargo >/dev/null || { echo "setup: cargo is missing; install Rust from https://rustup.rs" >&2; exit 1; }
