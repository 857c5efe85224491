#!/usr/bin/env bash
# Lint: ruff over the package, scripts and tests with pyproject.toml's rules (scripts/test.sh runs it first).
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/python -m ruff check --no-cache rslos3d scripts tests
