#!/usr/bin/env bash
# Set up, lint (scripts/lint.sh), then run the test suite. pytest's "no tests collected" (exit 5) is a failure here.
set -uo pipefail
cd "$(dirname "$0")/.."
RSLOS3D_EXTRAS="${RSLOS3D_EXTRAS:-} ray" bash scripts/setup.sh || exit 1
bash scripts/lint.sh || { echo "error: lint failed (scripts/lint.sh: ruff, then mypy; the message above says which)" >&2; exit 1; }
.venv/bin/python -m pytest "$@"
status=$?
if [ "$status" -eq 5 ]; then
    echo "error: pytest collected no tests" >&2
    exit 1
fi
exit "$status"
