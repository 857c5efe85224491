#!/usr/bin/env bash
# The main job on the embedded demo: set up, then render the demo dataset into demo/dataset
# (arm, background and object sweeps of the demo robot, with ground truth and a contact sheet).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m rslos3d.synth --out demo/dataset "$@"
