#!/usr/bin/env bash
# Lint (scripts/test.sh runs it first): ruff over the package, scripts and tests with pyproject.toml's rules, then
# mypy on the modules [tool.mypy] lists in pyproject.toml (the typed ones; the list grows as modules are touched).
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/python -m ruff check --no-cache rslos3d scripts tests \
    || { echo "error: ruff failed (.venv/bin/ruff check --fix mends the marked ones)" >&2; exit 1; }
.venv/bin/python -m mypy \
    || { echo "error: mypy failed on the typed modules ([tool.mypy] files in pyproject.toml): fix the types above" >&2
         exit 1; }
