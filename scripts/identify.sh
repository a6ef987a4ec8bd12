#!/usr/bin/env bash
# Identify a plate's parameters from recorded runs (docs/identification.md): the fit's values with
# their standard errors, the correlations, what these runs cannot determine and why; with --out a
# plant YAML for sim.sh --plant-params / --design-params (written only when the fit converged).
#
#   scripts/identify.sh BAG [BAG ...] [--params NAME,...] [--fix NAME=VALUE ...]
#                       [--start paper|hardware|FILE] [--validate BAG ...] [--out plant.yaml] [--json]
#
# Record the runs with scripts/hw.sh --scenario excite --controller afl (on the rig) or
# scripts/sim.sh ... --plant-params FILE (a simulated plate). Bags are only read. Exit 0:
# identified; 1: the fit failed (nothing written); 2: bad input (the reason on stderr).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
for arg; do case "$arg" in -h|--help) sed -n '2,11p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0;; esac; done
[ $# -gt 0 ] || { sed -n '6,7p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//' >&2; echo "identify.sh: error: no bag given" >&2; exit 2; }

# Like analyze.sh: set up the venv workspace on first use -- unless env.sh will pick a system ROS
# install (ros2 on PATH and a colcon-built ballplate_ws/install), where there is nothing to set up.
if [ -n "${BALLPLATE_USE_VENV:-}" ] || ! command -v ros2 >/dev/null 2>&1 \
   || [ ! -f "$repo/ballplate_ws/install/setup.bash" ]; then
  "$repo/scripts/setup.sh" >&2
fi
# shellcheck disable=SC1091  # the path is computed at run time: shellcheck cannot follow it
source "$repo/scripts/env.sh"

exec "$BALLPLATE_PYTHON" -m ballplate_bringup.identify "$@"
