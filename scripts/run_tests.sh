#!/usr/bin/env bash
# Run the test suite with the project's venv: scripts/run_tests.sh [pytest args...]
# Exit code: pytest's, except "no tests collected" (5), which is a failure here with a message:
# a CI run that tested nothing must not pass.
set -uo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."
VENV="${VENV:-.venv}"
PY="$VENV/bin/python"
if [[ ! -x "$PY" ]]; then
    echo "run_tests.sh: $PY not found; run ./setup.sh (or make setup) first" >&2
    exit 2
fi

# ROS 2 from PyPI wheels: the ament index lives in the venv prefix; no sourced install needed.
export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:-$(cd "$VENV" && pwd)}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"

"$PY" -m pytest "$@"
rc=$?
if [[ $rc -eq 5 ]]; then
    echo "run_tests.sh: error: pytest collected no tests (exit code 5); treating as failure" >&2
    exit 1
fi
exit $rc
