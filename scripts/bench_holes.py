"""Depth holes around the robot: the real LBR Med7 / ZED 2i frames against the synthetic stereo profiles (issue 33).

A stereo camera has no reading in the occlusion band beside a near surface, on the second imager's side (for the ZED
2i's right imager at +x: left of the robot). ``synth.hole_stats`` measures the share of pixels without a reading in
bands 0-5, 5-10, 10-20, 20-30 px outside the robot's outline, on its left and on its right, over all such pixels and
over those beside a depth edge (the background 40 px out read and 10 % farther than the robot). Measured on:

- ``med7 (real)``: the 5 real frames of ``../shared/assets`` (960x540, the robot 1.1-1.4 m away before a room 2.7 m
  away; its SAM2 masks as the robot);
- ``zed2i`` / ``realsense-d435`` / ``stereo`` (synthetic): the Med7's URDF at the same 5 joint readings, seen by the
  same camera (pose and intrinsics), in synth's textured room, with ``synth --sensor zed2i``, the D435 profile (at
  this camera's focal length) and the older ``stereo`` model; the robot is the render's label.

    .venv/bin/python scripts/bench_holes.py [--out WORK/bench_holes.md] [--sensors zed2i realsense-d435 stereo]

Prints the tables (and writes them to ``--out`` as markdown, with the JSON beside it).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from rslos3d.contract import LABEL_ROBOT
from rslos3d.imageio import write_text_atomic
from rslos3d.robot import RobotModel
from rslos3d.sweep import read_sweep
from rslos3d.synth.hole_stats import SIDES, HoleStats, HoleStatsConfig, hole_stats
from rslos3d.synth.noise import SENSORS, apply_sensor_noise
from rslos3d.synth.render import LightingConfig, Placed, render
from rslos3d.synth.room import build_room
from rslos3d.synth.surfaces import robot_surfaces
from rslos3d.testing import write_med7_sweep

REPO = Path(__file__).resolve().parents[1]
ASSETS = REPO.parent / "shared" / "assets"
ROOM_SEED = 3
"""The synthetic room's colours and clutter (``synth.room.build_room``)."""


def measure(assets: Path, sensors: list[str], seed: int = 0) -> dict[str, HoleStats]:
    """``hole_stats`` summed over the 5 Med7 frames: the real depth (``med7 (real)``) and each sensor's render."""
    config = HoleStatsConfig()
    with tempfile.TemporaryDirectory() as tmp:
        sweep = read_sweep(write_med7_sweep(assets, Path(tmp)))
        robot = RobotModel(sweep.robot.urdf)
        links = robot_surfaces(robot)
        camera = sweep.camera
        room = build_room(np.random.default_rng(ROOM_SEED))
        results: dict[str, HoleStats] = {}
        for frame in sweep.frames:
            real = hole_stats(sweep.load_depth_m(frame), sweep.load_gt(frame) == LABEL_ROBOT, config)
            results["med7 (real)"] = results["med7 (real)"] + real if "med7 (real)" in results else real
            T_base_link = robot.forward_kinematics(robot.joint_vector(frame.joints))
            T_base_camera = robot.camera_pose(T_base_link, camera)
            placed = [Placed(s, np.eye(4)) for s in room] + [Placed(s, T_base_link[link]) for link, s in links]
            for name in sensors:
                noise = SENSORS[name]()
                rng = np.random.default_rng([seed, int(frame.id)])
                view = render(placed, camera, T_base_camera, rng, LightingConfig(), noise.baseline_m)
                depth_m = apply_sensor_noise(view.depth_m, view.incidence_rad, view.projector_visible,
                                             view.albedo_luma, view.rgb, camera.fx, rng, noise, view.shiny)
                stats = hole_stats(np.round(depth_m, 3), view.label == LABEL_ROBOT, config)
                results[name] = results[name] + stats if name in results else stats
    return results


def markdown(results: dict[str, HoleStats]) -> str:
    """Two tables: all pixels of each band, and those beside a depth edge; per source left / right missing shares."""
    names = list(results)
    header = "| band outside the robot | " + " | ".join(f"{n}: left / right" for n in names) + " |"
    rule = "|---|" + "---|" * len(names)

    def table(edge: bool) -> list[str]:
        lines = [header, rule]
        bands = list(next(iter(results.values())).bands)
        for band in bands:
            cells = []
            for name in names:
                counts = results[name].bands[band]
                shares = [counts[side].edge_share if edge else counts[side].share for side in SIDES]
                cells.append(" / ".join(f"{100 * s:.0f} %" for s in shares))
            lines.append(f"| {band[0]}-{band[1]} px | " + " | ".join(cells) + " |")
        far = [results[n].far.edge_share if edge else results[n].far.share for n in names]
        lines.append("| beyond 30 px | " + " | ".join(f"{100 * s:.0f} %" for s in far) + " |")
        return lines

    pixels = {n: sum(results[n].bands[b][s].edge_pixels for b in results[n].bands for s in SIDES) for n in names}
    return "\n".join(["Share of pixels without a reading, all pixels of each band:", "", *table(False), "",
                      "Beside a depth edge (the background 40 px out read and 10 % farther than the robot; pixels: "
                      + ", ".join(f"{n} {pixels[n]}" for n in names) + "):", "", *table(True)]) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sensors", nargs="+", choices=tuple(SENSORS),
                        default=["zed2i", "realsense-d435", "stereo"],
                        help="synthetic sensor models to compare with the real frames (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="noise seed of the synthetic renders")
    parser.add_argument("--out", type=Path, help="write the tables here (markdown) and the figures beside (.json)")
    args = parser.parse_args()
    if not ASSETS.is_dir():
        parser.error(f"{ASSETS} is missing (the real Med7 frames)")
    results = measure(ASSETS, args.sensors, args.seed)
    text = markdown(results)
    print(text)
    if args.out is not None:
        write_text_atomic(args.out, text)
        write_text_atomic(args.out.with_suffix(".json"),
                          json.dumps({name: stats.to_dict() for name, stats in results.items()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
