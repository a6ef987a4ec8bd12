#!/usr/bin/env bash
# Run a study: a spec's grid of headless closed-loop runs on Dask (python -m ballplate_bringup.sweep).
#
#   scripts/sweep.sh SPEC.yaml [--workers N] [--scheduler tcp://HOST:8786] [--out DIR] [--resume]
#                    [--dry-run] [--quiet]
#
# Without --scheduler: a local cluster on 127.0.0.1, one worker per core. DIR (default
# studies/out/<spec name>) gets results.parquet/.csv (one row per run), summary.md and figures.
# docs/sweeps.md has the spec format and the two-machine recipe.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
case "${1:-}" in -h|--help) sed -n '2,9p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0;; esac

# Like sim.sh: set up the venv workspace on first use -- unless env.sh will pick a system ROS
# install (ros2 on PATH and a colcon-built ballplate_ws/install), where there is nothing to set up.
if [ -n "${BALLPLATE_USE_VENV:-}" ] || ! command -v ros2 >/dev/null 2>&1 \
   || [ ! -f "$repo/ballplate_ws/install/setup.bash" ]; then
  "$repo/scripts/setup.sh"
fi
# shellcheck disable=SC1091  # the path is computed at run time: shellcheck cannot follow it
source "$repo/scripts/env.sh"

exec "$BALLPLATE_PYTHON" -m ballplate_bringup.sweep "$@"
