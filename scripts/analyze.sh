#!/usr/bin/env bash
# Analyse recorded runs: the metrics JSON of each bag, a side-by-side report.md and comparison
# figures in the style of the paper's Figs. 6-12 (python -m ballplate_record.report).
#
#   scripts/analyze.sh BAG [BAG ...] [--out DIR] [--labels L ...] [--scenario S]
#                      [--no-run-figures] [--dry-run]
#
# DIR (default out/report-<date>) gets report.md, path/xy_time/error/plate_angles/torques/gains.png
# and, per bag, <label>/metrics.json plus that run's own figures. Bags are only read.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

usage() { sed -n '2,9p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }
die() { echo "analyze.sh: error: $*" >&2; exit 2; }

bags=() args=() out="" dry_run=0
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out="${2:?--out needs a directory}"; shift 2;;
    --scenario) args+=(--scenario "${2:?--scenario needs a value}"); shift 2;;
    --labels) shift; args+=(--labels)
              while [ $# -gt 0 ] && [[ "$1" != --* ]]; do args+=("$1"); shift; done;;
    --no-run-figures) args+=(--no-run-figures); shift;;
    --dry-run) dry_run=1; shift;;
    -h|--help) usage; exit 0;;
    -*) usage >&2; die "unknown option '$1'";;
    *) bags+=("$1"); shift;;
  esac
done
[ "${#bags[@]}" -gt 0 ] || { usage >&2; die "no bag given"; }
out="${out:-$repo/out/report-$(date +%Y%m%d-%H%M%S)}"

if [ "$dry_run" = 1 ]; then
  echo "python -m ballplate_record.report ${bags[*]} --out $out ${args[*]}"
  exit 0
fi
for bag in "${bags[@]}"; do [ -f "$bag" ] || die "bag '$bag' not found"; done

# Like sim.sh: set up the venv workspace on first use -- unless env.sh will pick a system ROS
# install (ros2 on PATH and a colcon-built ballplate_ws/install), where there is nothing to set up.
if [ -n "${BALLPLATE_USE_VENV:-}" ] || ! command -v ros2 >/dev/null 2>&1 \
   || [ ! -f "$repo/ballplate_ws/install/setup.bash" ]; then
  "$repo/scripts/setup.sh"
fi
# shellcheck disable=SC1091  # the path is computed at run time: shellcheck cannot follow it
source "$repo/scripts/env.sh"

exec "$BALLPLATE_PYTHON" -m ballplate_record.report "${bags[@]}" --out "$out" "${args[@]}"
