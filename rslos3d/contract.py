"""The data contract's constants: the values of label images (DESIGN.md, "Data contract") and the reference width."""

from __future__ import annotations

LABEL_BACKGROUND = 0
"""Label images (``gt/<id>.png``, ``OUT/labels/<sweep>/<id>.png``, 8-bit): neither robot nor held object."""
LABEL_ROBOT = 1
"""The robot (arm, gripper, every link of the URDF)."""
LABEL_OBJECT = 2
"""The held object."""
LABEL_IGNORE = 255
"""Ground truth only: pixels left out of every score."""

REFERENCE_WIDTH_PX = 640
"""Image width the paper's pixel parameters are given at (640x480): sizes in px at 640 wide scale with the width."""
REFERENCE_AREA_PX = REFERENCE_WIDTH_PX * 480
"""Pixel counts in configs are given for 640x480 images (the paper's) and scale with the image area."""
