"""Camera-joint time offset: a sweep whose joint stamps were shifted by a known amount is found out and corrected."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pytest

from rslos3d.collect import main as collect_main
from rslos3d.contract import LABEL_ROBOT
from rslos3d.imageio import write_png
from rslos3d.robot import RobotModel
from rslos3d.sweep import FrameRecord, read_sweep, write_sweep_json
from rslos3d.synth.__main__ import main as synth_main
from rslos3d.synth.dataset import SceneRenderer, SynthConfig
from rslos3d.time_offset import TimeOffsetConfig, joints_at, shift_frames

FRAMES, STEP_S, SHIFT_S = 10, 0.1, 0.06
"""10 frames 100 ms apart; the joint readings are stamped 60 ms late (each frame lists the joints of 60 ms later)."""


@pytest.fixture(scope="module")
def shifted_sweep(tmp_path_factory) -> tuple[Path, Path]:
    """(an arm sweep turning its arm smoothly whose joints lead the images by SHIFT_S, the same with true joints)."""
    root = tmp_path_factory.mktemp("offset")
    assert synth_main(["--out", str(root), "--frames", "2", "--size", "320x240", "--objects", "mug",
                       "--arm-sweeps", "1", "--background-frames", "1"]) == 0
    template = read_sweep(root / "sweeps" / "arm_00")
    robot = RobotModel(template.robot.urdf)
    renderer = SceneRenderer(robot, template.camera, SynthConfig(), np.random.default_rng(0),
                             template.robot.gripper_link)
    q0 = robot.joint_vector(template.frames[0].joints)
    names = list(robot.joint_names)
    speed = np.zeros(len(names))  # rad/s: the arm flexes and the wrist turns while the camera stays
    for name, rate in (("arm_flex_joint", 0.8), ("wrist_flex_joint", 1.5), ("arm_roll_joint", -0.5)):
        speed[names.index(name)] = rate
    q_at = lambda t: q0 + speed * t  # noqa: E731
    folders = {}
    for variant, lag in (("true", 0.0), ("shifted", SHIFT_S)):
        sweep = root / "sweeps" / f"arm_{variant}"
        frames = []
        for i in range(FRAMES):
            t = i * STEP_S
            if variant == "true":
                rgb, depth, gt = renderer.frame(q_at(t))
                for folder, image in (("rgb", rgb), ("depth", depth), ("gt", gt)):
                    write_png(sweep / folder / f"{i:06d}.png", image)
            frames.append(FrameRecord(f"{i:06d}", t, MappingProxyType(dict(zip(names, map(float, q_at(t + lag)))))))
        if variant == "shifted":  # the same images
            for folder in ("rgb", "depth", "gt"):
                shutil.copytree(root / "sweeps" / "arm_true" / folder, sweep / folder)
        write_sweep_json(type(template)(sweep.resolve(), "arm", None, template.robot, template.camera, tuple(frames),
                                        template.camera_ref))
        folders[variant] = sweep
    return folders["shifted"], folders["true"]


def test_joints_are_interpolated_in_time_and_held_at_the_ends():
    frames = [FrameRecord(str(i), float(i), MappingProxyType({"a": 2.0 * i})) for i in range(3)]
    assert [q["a"] for q in joints_at(frames, np.array([-1.0, 0.5, 1.25, 9.0]))] == [0.0, 1.0, 2.5, 4.0]


def test_config_validation():
    with pytest.raises(ValueError, match=r"field 'coarse_step_s': expected a finite number in \[fine_step_s, "
                                         r"window_s\] \(\[0\.005, 0\.15\]\), got 1\.0$"):
        TimeOffsetConfig(coarse_step_s=1.0)
    with pytest.raises(ValueError, match=r"field 'max_frames': expected an integer >= 1, got 0$"):
        TimeOffsetConfig(max_frames=0)


def test_a_known_shift_is_found_applied_and_reported(shifted_sweep, tmp_path):
    shifted, true = shifted_sweep
    out = tmp_path / "auto"
    assert collect_main([str(shifted), "--out", str(out), "--time-offset", "auto"]) == 0
    report = json.loads((out / "report.json").read_text())
    found = report["time_offset"]
    assert found["mode"] == "auto" and found["offset_s"] == pytest.approx(-SHIFT_S, abs=0.011), found
    assert found["sweeps_shifted"] == ["arm_shifted"]
    assert "Camera-joint time offset" in (out / "report.md").read_text()
    # The corrected joints are the true ones, and the robot labels recover what the shift cost.
    corrected = shift_frames(read_sweep(shifted), found["offset_s"])
    truth = read_sweep(true)
    for a, b in zip(corrected.frames[1:], truth.frames[1:]):  # frame 0 has no joints before it to go back to
        assert max(abs(a.joints[k] - b.joints[k]) for k in a.joints) < 0.02
    iou = lambda folder: _robot_iou(folder, truth)  # noqa: E731
    plain = tmp_path / "plain"
    assert collect_main([str(shifted), "--out", str(plain)]) == 0
    given = tmp_path / "given"
    assert collect_main([str(shifted), "--out", str(given), "--time-offset", str(-SHIFT_S)]) == 0
    assert json.loads((given / "report.json").read_text())["time_offset"]["mode"] == "given"
    assert iou(out) > iou(plain) and iou(given) > iou(plain)


def test_a_bad_offset_is_refused_by_the_cli(shifted_sweep, tmp_path, capsys):
    with pytest.raises(SystemExit):
        collect_main([str(shifted_sweep[0]), "--out", str(tmp_path / "o"), "--time-offset", "soon"])
    assert "expected 'auto' or a number of seconds" in capsys.readouterr().err


def _robot_iou(out: Path, truth) -> float:
    from rslos3d.imageio import read_label

    ious = []
    for frame in truth.frames:
        path = out / "labels" / "arm_shifted" / f"{frame.id}.png"
        if not path.exists():  # a skipped frame scores 0
            ious.append(0.0)
            continue
        label = read_label(path) == LABEL_ROBOT
        gt = truth.load_gt(frame) == LABEL_ROBOT
        ious.append((label & gt).sum() / max((label | gt).sum(), 1))
    return float(np.mean(ious))
