#!/usr/bin/env bash
# One-time (and cheap repeated) set-up: .venv/ with ROS 2 Jazzy from the ros-jazzy-* wheels and
# the pinned requirements, then a colcon build of ballplate_ws into it. Idempotent: it redoes a
# step only when its inputs changed (hash stamps in .venv/). Source scripts/env.sh afterwards,
# or let the other scripts do it.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$repo/.venv"
py="${PYTHON:-python3.11}"
log() { printf '[setup] %s\n' "$*" >&2; }

# A system ROS install with the workspace built by its own colcon (the Docker image, a ROS
# machine): nothing to set up here; scripts/env.sh uses that install.
if [ -z "${BALLPLATE_USE_VENV:-}" ] && command -v ros2 >/dev/null 2>&1 && [ -f "$repo/ballplate_ws/install/setup.bash" ]; then
  exit 0
fi

hash_of() { cat "$@" 2>/dev/null | sha256sum | cut -d' ' -f1; }

if ! command -v "$py" >/dev/null 2>&1; then
  py=python3
  "$py" -c 'import sys; assert sys.version_info[:2] == (3, 11)' 2>/dev/null || {
    echo "error: Python 3.11 is required (python3.11 not found; set PYTHON=/path/to/python3.11)" >&2; exit 1; }
fi

req_hash="$(hash_of "$repo/requirements.txt")"
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$venv/.requirements.sha256" 2>/dev/null)" != "$req_hash" ]; then
  log "creating/updating $venv (first run takes about a minute)"
  [ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --upgrade pip
  "$venv/bin/python" -m pip install --quiet -r "$repo/requirements.txt"
  echo "$req_hash" > "$venv/.requirements.sha256"
fi

# Rebuild when any package's build description changes. --symlink-install keeps Python sources
# live, so editing a module needs no rebuild; adding an executable or a data file does.
ws="$repo/ballplate_ws"
build_inputs=$(cd "$ws" && find src -name setup.py -o -name setup.cfg -o -name package.xml -o -path '*/config/*.yaml' -o -path '*/resource/*' | sort)
# shellcheck disable=SC2086  # the list is split into its paths on purpose (none has a space)
build_hash="$( (echo "$build_inputs"; cd "$ws" && cat $build_inputs) | sha256sum | cut -d' ' -f1)"
if [ ! -d "$ws/install" ] || [ "$(cat "$venv/.build.sha256" 2>/dev/null)" != "$build_hash" ]; then
  log "building ballplate_ws with colcon"
  mkdir -p "$ws/log"
  (cd "$ws" && "$venv/bin/colcon" --log-base log build --symlink-install \
      --event-handlers console_direct- >"$ws/log/last_build_output.txt" 2>&1) || {
    mkdir -p "$ws/log"; cat "$ws/log/last_build_output.txt" >&2 2>/dev/null
    echo "error: colcon build failed" >&2; exit 1; }
  # Make every workspace package importable from .venv/bin/python (colcon's develop install
  # writes egg-links, which Python's site module does not read).
  site="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
  : > "$site/ballplate_ws.pth"
  for link in "$ws"/install/*/lib/python3.11/site-packages/*.egg-link; do
    head -n1 "$link" >> "$site/ballplate_ws.pth"
  done
  echo "$build_hash" > "$venv/.build.sha256"
fi
