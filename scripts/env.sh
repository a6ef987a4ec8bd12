# Sourced by every ballplate script (and by you, for a shell: `source scripts/env.sh`).
# Puts the workspace on the path and keeps DDS on this machine's loopback.
# Where ROS 2 Jazzy is installed system-wide and the workspace was built with its colcon
# (ballplate_ws/install/setup.bash exists and ros2 is on PATH), that install is used; otherwise
# the .venv/ made by scripts/setup.sh.
_bp_repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export BALLPLATE_REPO="$_bp_repo"
export BALLPLATE_WS="$_bp_repo/ballplate_ws"

# DDS discovery stays on loopback unless the caller chose otherwise, and each run gets a domain
# of its own so parallel runs (and tests) never hear each other.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 90) + 10 ))}"

if [ -z "${BALLPLATE_USE_VENV:-}" ] && command -v ros2 >/dev/null 2>&1 && [ -f "$BALLPLATE_WS/install/setup.bash" ]; then
  BALLPLATE_ROS=system
  # shellcheck disable=SC1091
  source "$BALLPLATE_WS/install/setup.bash"
  BALLPLATE_PYTHON="$(command -v python3)"
else
  BALLPLATE_ROS=venv
  if [ ! -x "$_bp_repo/.venv/bin/python" ] || [ ! -d "$BALLPLATE_WS/install" ]; then
    echo "error: ballplate is not set up: run scripts/setup.sh (or scripts/test.sh, which does it)" >&2
    return 1 2>/dev/null || exit 1
  fi
  export PATH="$_bp_repo/.venv/bin:$PATH"
  for _bp_pkg in "$BALLPLATE_WS"/install/*/; do
    case ":${AMENT_PREFIX_PATH:-}:" in *":${_bp_pkg%/}:"*) ;; *) export AMENT_PREFIX_PATH="${_bp_pkg%/}${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}";; esac
  done
  BALLPLATE_PYTHON="$_bp_repo/.venv/bin/python"
fi
export BALLPLATE_ROS BALLPLATE_PYTHON

# bp_exe PKG EXE: the command that starts an installed executable, `ros2 run` where the CLI
# exists, else the file ros2 run would resolve (install/PKG/lib/PKG/EXE).
bp_exe() {
  if [ "$BALLPLATE_ROS" = system ]; then
    echo "ros2 run $1 $2"
  else
    echo "$BALLPLATE_WS/install/$1/lib/$1/$2"
  fi
}
unset _bp_pkg
