"""Files that ship with rslos3d: the demo robot, its synth profile and the demo head camera."""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
DEMO_ROBOT_URDF = REPO_ROOT / "data" / "robots" / "demo_hsr" / "robot.urdf"
DEMO_CAMERA = REPO_ROOT / "calib" / "demo_head_camera.json"
#: The objects of the embedded demo: dark, saturated, wooden and light (robot-coloured) ones.
DEMO_OBJECTS = ("mug", "banana", "hammer", "plate")
#: Where the embedded demo dataset is rendered on first use (``collect`` with no input).
DEMO_DATASET = REPO_ROOT / "demo" / "dataset"
