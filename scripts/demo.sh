#!/usr/bin/env bash
# The main job on the embedded demo: set up, then `collect` with no input — it renders the demo
# dataset into demo/dataset on first use (arm, background and object sweeps with ground truth),
# labels every frame into demo/out — then scores the labels against the ground truth.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m rslos3d.collect --out demo/out "$@"
.venv/bin/python -m rslos3d.evaluate demo/out --gt demo/dataset
