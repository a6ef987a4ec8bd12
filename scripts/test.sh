#!/usr/bin/env bash
# The whole test suite: set-up on first use, then pytest over every package and the repo tests.
# Extra arguments go to pytest (e.g. scripts/test.sh -k plant -x).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/scripts/setup.sh"
# shellcheck disable=SC1091  # the path is computed at run time: shellcheck cannot follow it
source "$repo/scripts/env.sh"
cd "$repo"
exec "$BALLPLATE_PYTHON" -m pytest "$@"
