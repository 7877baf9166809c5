#!/usr/bin/env bash
# Installs what a fresh machine lacks for hoverguard; does nothing when all is there.
#   --bench       kept for older instructions: cyclictest is always installed now
#   --rt [USER]   lets USER (default: $SUDO_USER) get every real-time setting
#                 without root, as JACK and PipeWire do for audio: a group
#                 `realtime` with rtprio 95 and unlimited memlock in
#                 /etc/security/limits.d/, and a udev rule that gives that
#                 group /dev/cpu_dma_latency. Needs root; only when asked.
set -euo pipefail

rt=0 rt_user=""
while [ $# -gt 0 ]; do
  case "$1" in
    --bench) ;;
    --rt)
      rt=1
      if [ $# -gt 1 ] && [ "${2#-}" = "$2" ]; then rt_user="$2"; shift; fi
      ;;
    *) echo "setup.sh: unknown argument \`$1\` (use --bench, --rt [USER])" >&2; exit 2 ;;
  esac
  shift
done

sudo=""
[ "$(id -u)" -ne 0 ] && sudo="sudo"

need=()
# plots are drawn with a TrueType font
if ! ls /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf >/dev/null 2>&1 && [ -z "${HOVERGUARD_FONT:-}" ]; then
  need+=(fonts-dejavu-core)
fi
# runtime bench (and its test) compare against cyclictest (Debian's rt-tests)
if ! command -v cyclictest >/dev/null; then
  need+=(rt-tests)
fi
# the launch tests close a tmux session under a flight
if ! command -v tmux >/dev/null; then
  need+=(tmux)
fi
# the MAVLink test's ground station runs in a venv (target/pyenv)
if ! command -v python3 >/dev/null || ! python3 -c 'import venv, ensurepip' >/dev/null 2>&1; then
  need+=(python3 python3-venv)
fi
if [ ${#need[@]} -gt 0 ]; then
  echo "setup: installing ${need[*]}" >&2
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${need[@]}"
fi

# pymavlink and MAVProxy, pinned, for tests/mavlink.rs; the mcap reader for
# tests/launch.rs; iceoryx2's Python package for examples/python/
here="$(cd "$(dirname "$0")/.." && pwd)"
venv="$here/target/pyenv"
want="$(cat "$here/scripts/requirements-gcs.txt" "$here/scripts/requirements-mavproxy.txt" "$here/scripts/requirements-mcap.txt" "$here/scripts/requirements-nodes.txt")"
if [ "$want" != "$(cat "$venv/requirements.stamp" 2>/dev/null)" ]; then
  echo "setup: installing the ground stations' Python packages into $venv" >&2
  python3 -m venv "$venv"
  pip=("$venv/bin/pip" install -q --disable-pip-version-check)
  "${pip[@]}" -r "$here/scripts/requirements-gcs.txt"
  "${pip[@]}" --no-deps -r "$here/scripts/requirements-mavproxy.txt"
  "${pip[@]}" -r "$here/scripts/requirements-mcap.txt"
  "${pip[@]}" -r "$here/scripts/requirements-nodes.txt"
  printf '%s' "$want" >"$venv/requirements.stamp"
fi

if [ "$rt" = 1 ]; then
  rt_user="${rt_user:-${SUDO_USER:-}}"
  if [ -z "$rt_user" ] || ! id "$rt_user" >/dev/null 2>&1; then
    echo "setup.sh --rt: name an existing user: scripts/setup.sh --rt USER (got \`$rt_user\`)" >&2
    exit 2
  fi
  $sudo groupadd -f realtime
  $sudo usermod -aG realtime "$rt_user"
  # SCHED_FIFO up to 95 (the loops use 70 and 80) and no memlock limit
  printf '# hoverguard: real time for the group realtime (written by scripts/setup.sh --rt)\n@realtime - rtprio 95\n@realtime - memlock unlimited\n' |
    $sudo tee /etc/security/limits.d/95-hoverguard-realtime.conf >/dev/null
  # /dev/cpu_dma_latency is root's 0600 by default
  $sudo mkdir -p /etc/udev/rules.d
  printf '# hoverguard: the group realtime may hold /dev/cpu_dma_latency (written by scripts/setup.sh --rt)\nKERNEL=="cpu_dma_latency", GROUP="realtime", MODE="0660"\n' |
    $sudo tee /etc/udev/rules.d/70-hoverguard-cpu-dma-latency.rules >/dev/null
  if command -v udevadm >/dev/null && udevadm control --ping >/dev/null 2>&1; then
    $sudo udevadm control --reload
    $sudo udevadm trigger --sysname-match=cpu_dma_latency
  else
    # no udev daemon (a container or a minimal VM): apply the rule by hand until the next boot
    $sudo chgrp realtime /dev/cpu_dma_latency
    $sudo chmod 0660 /dev/cpu_dma_latency
  fi
  echo "setup: $rt_user is in the group realtime (rtprio 95, memlock unlimited, /dev/cpu_dma_latency)." >&2
  echo "setup: it takes effect at $rt_user's next login; check with: runtime doctor" >&2
fi

command -v cargo >/dev/null || { echo "setup: cargo is missing; install Rust from https://rustup.rs" >&2; exit 1; }
