#!/usr/bin/env bash
# The test suite: sets itself up (scripts/setup.sh, idempotent), then pytest on test/.
# Extra arguments go to pytest (e.g. scripts/test.sh -k conversions). No test run is a failure.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
scripts/setup.sh
# shellcheck disable=SC1091
source scripts/env.sh
set +e
# test paths given: run those; else the whole suite
targets=(test); for a in "$@"; do case $a in -*) ;; *) [ -e "${a%%::*}" ] && targets=() ;; esac; done
python -m pytest "${targets[@]}" -ra --durations=15 "$@"
rc=$?
set -e
if [ "$rc" = 5 ]; then echo "scripts/test.sh: no test ran: failing" >&2; exit 1; fi
exit "$rc"
