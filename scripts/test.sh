#!/usr/bin/env bash
# The whole test suite: set-up on first use, then pytest over every package and the repo tests.
# Extra arguments go to pytest as one run (e.g. scripts/test.sh -k plant -x). Without any, two
# runs: the tests not marked integration (pure cores: no process, no DDS) on
# BALLPLATE_TEST_WORKERS workers (default: one per core, pytest-xdist), then the integration tests
# one at a time, since real-time runs must not share the CPU with other tests. The numba kernels
# are compiled into their cache before the workers start (two workers compiling one kernel would
# both write its cache file). Exit status: non-zero when either run failed.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/scripts/setup.sh"
# shellcheck disable=SC1091  # the path is computed at run time: shellcheck cannot follow it
source "$repo/scripts/env.sh"
cd "$repo"
if [ "$#" -gt 0 ]; then exec "$BALLPLATE_PYTHON" -m pytest "$@"; fi
"$BALLPLATE_PYTHON" tools/warm_kernels.py
status=0
workers=(-n "${BALLPLATE_TEST_WORKERS:-auto}")
if ! "$BALLPLATE_PYTHON" -c 'import xdist' 2>/dev/null; then  # a system Python without pytest-xdist
  echo "test.sh: pytest-xdist is not installed: the first pass runs on one worker" >&2
  workers=()
fi
"$BALLPLATE_PYTHON" -m pytest -m "not integration" "${workers[@]}" || status=$?
"$BALLPLATE_PYTHON" -m pytest -m integration || status=$?
exit "$status"
