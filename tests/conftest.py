"""Shared fixtures: paths to ../shared/assets (skipped on a user's machine, required in CI), small scenes and the bag
tests' synthetic sweep."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from rslos3d.camera import Camera

REPO = Path(__file__).resolve().parents[1]
SHARED_ASSETS = REPO.parent / "shared" / "assets"


@pytest.fixture(scope="session")
def shared_assets() -> Path:
    """``../shared/assets``; a test needing it is skipped when it is absent, except in CI where that fails."""
    if not SHARED_ASSETS.is_dir():
        if os.environ.get("CI"):
            pytest.fail(f"{SHARED_ASSETS} is missing; CI must run with ../shared beside the clone")
        pytest.skip("../shared/assets not present (a user's machine)")
    return SHARED_ASSETS


@pytest.fixture(scope="session")
def synth(tmp_path_factory):
    """The synthetic arm sweep as arrays that the bag tests' bags are made from (``bag_writing.Synth``), rendered
    once a session; tests read it, never change it."""
    from bag_writing import make_synth  # the bag tests' helpers (rosbags' writers): loaded only where used

    return make_synth(tmp_path_factory.mktemp("synth"))


@pytest.fixture
def small_camera() -> Camera:
    """A 64x48 pinhole camera (f = 50 px) mounted at a link's origin, looking along the link's +x."""
    T_link_camera = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=float)
    return Camera(64, 48, np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]]), np.zeros(5), 0.001, "base",
                  T_link_camera)


TWO_LINK_URDF = """<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.5"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <link name="upper">
    <visual><origin xyz="0.2 0 0"/><geometry><box size="0.4 0.05 0.05"/></geometry></visual>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper"/><child link="lower"/>
    <origin xyz="0.4 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/>
  </joint>
  <link name="lower">
    <visual><origin xyz="0.15 0 0"/><geometry><cylinder radius="0.02" length="0.3"/></geometry></visual>
    <visual><origin xyz="0.3 0 0"/><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <joint name="tool" type="fixed">
    <parent link="lower"/><child link="tip"/><origin xyz="0.3 0 0"/>
  </joint>
  <link name="tip"/>
  <transmission name="t1"><type>transmission_interface/SimpleTransmission</type>
    <joint name="shoulder"><hardwareInterface>PositionJointInterface</hardwareInterface></joint>
    <actuator name="m1"><mechanicalReduction>100</mechanicalReduction></actuator>
  </transmission>
</robot>
"""


@pytest.fixture
def two_link_urdf(tmp_path: Path) -> Path:
    """A 2-link arm written inline: shoulder (z) at 0.5 m, upper arm 0.4 m, elbow (y), forearm 0.3 m to 'tip'."""
    path = tmp_path / "two_link.urdf"
    path.write_text(TWO_LINK_URDF)
    return path


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """``tiny_dataset(frames)``: a synthetic dataset of the demo robot at 160x120 (arm_00 and object_mug of ``frames``
    frames, background_00 of 1; sweep.json files point to ../../calib and ../../robots), made once per frame count."""
    from rslos3d.synth.__main__ import main as synth_main

    made: dict[int, Path] = {}

    def make(frames: int) -> Path:
        if frames not in made:
            out = tmp_path_factory.mktemp(f"tiny_dataset_{frames}")
            assert synth_main(["--out", str(out), "--frames", str(frames), "--size", "160x120", "--objects", "mug",
                               "--arm-sweeps", "1", "--background-frames", "1"]) == 0
            made[frames] = out
        return made[frames]
    return make


LONG_OPTIONS = ("--arm-mask", "model")
"""collect's options for the long dataset: object sweeps without an SRN (the arm subtracted as rendered from the URDF's
meshes), so a run lasts seconds."""
ARM_REPEATS, OBJECT_REPEATS = 10, 3
"""The long dataset's arm sweep is 40 frames, its object sweep 12: a run long enough to kill, disturb or fill a disk."""


@pytest.fixture(scope="session")
def long_run(tiny_dataset, tmp_path_factory) -> tuple[Path, Path]:
    """(the long dataset: ``tiny_dataset(4)`` with its arm and object sweeps lengthened, the output of one
    uninterrupted ``collect`` over it with ``LONG_OPTIONS``): what the fault tests compare their runs with."""
    from rslos3d.collect import main as collect_main
    from rslos3d.testing import lengthen_sweep

    root = tmp_path_factory.mktemp("long")
    shutil.copytree(tiny_dataset(4), root / "data")
    lengthen_sweep(root / "data" / "sweeps" / "arm_00", ARM_REPEATS)
    lengthen_sweep(root / "data" / "sweeps" / "object_mug", OBJECT_REPEATS)
    assert collect_main([str(root / "data"), "--out", str(root / "reference"), *LONG_OPTIONS]) == 0
    return root / "data", root / "reference"
