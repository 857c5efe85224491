"""Labels on real frames: objects composited into recorded arm sweeps (``synth composite``), labelled by ``collect``,
scored by DESIGN.md's rule. The development set of the labels (issue 24).

Recordings (``WORK/recordings/``):

- ``med7``: the 5 real LBR Med7 / ZED 2i frames of ``../shared/assets`` (960x540, hand about 1 m from the camera,
  a 10 cm flange adapter the URDF does not model, SAM2 robot masks as the robot's gt);
- ``panda_far``: a synthetic stereo recording (1280x720, ``synth --sensor stereo``) of the Panda moving its whole arm
  through 10 poses 1.9 m from a stand camera, the camera file then put 4 mm / 0.3 deg off (a real calibration is
  never exact; the objects are placed with the file's camera, the robot was seen by the true one).

- ``panda_d435`` (issue 33): a synthetic RealSense D435 recording (1280x720, ``synth --sensor realsense-d435``: the
  occlusion bands beside every depth edge, the colour registration's share on the other side, dark / shiny / grazing
  dropout) of the Panda moving its whole arm through 10 poses 1.75 m from a stand camera on the other side than
  panda_far (the D435's colour intrinsics, fx 920 px), the camera file put 4 mm / 0.3 deg off as panda_far's;
- ``panda_d435_filled``: the same scene and seed with ``--sensor realsense-d435-filled`` (librealsense's hole filling:
  the bands hold wrong readings instead of none).

Sets: each a composite dataset (``synth composite REC --objects ... --seed S``) of one recording. ``dev`` is what
labelling changes are chosen on; ``check`` (other seeds *and* other objects) is only looked at to check them::

    .venv/bin/python scripts/bench_real.py --work WORK --sets dev      # choose on these
    .venv/bin/python scripts/bench_real.py --work WORK --sets check    # then check here, once

The far sets (issue 33: ``far_dev``, ``far_check``, ``far_holdout``) composite into the D435 recordings with the
sensor's own holes on the object (``CompositeConfig.sensor_holes``): objects held 2-6 cm off the hand touching
nothing (``clear``), in front of the hand between it and the camera (``front``), small ones of 15-25 mm
(``small``), dark and shiny thin ones with few readings (``dark``), and a mix in the hole-filled recording
(``mixed``). ``far_dev`` is chosen on, ``far_check`` (other seeds and objects) checks it, and ``far_holdout`` (other
seeds and objects again) is **never tuned on**: it is run once, when a change is final::

    .venv/bin/python scripts/bench_real.py --work WORK --sets far_dev
    .venv/bin/python scripts/bench_real.py --work WORK --sets far_dev --composite-only   # build the sets, no collect

Each set is labelled by ``collect`` with its defaults (the SRN trained on the set's own arm sweep; the sets of one
recording share that arm sweep, so the SRN is trained once per recording and given to the others with ``--srn``:
the same arm labels give the same network). Printed and written to ``WORK/bench_real.md`` / ``.json``: per set the
object mIoU by DESIGN.md's rule for pass 2 (the labels) and pass 1, precision and recall, the worst sweep's pass 2
minus pass 1, the robot IoU of the arm sweep and the seconds; per object pass 1 / pass 2.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from rslos3d.camera import read_camera, write_camera
from rslos3d.evaluation import evaluate
from rslos3d.imageio import write_json_atomic, write_text_atomic
from rslos3d.pipeline import ARM_MASKS, CollectConfig, collect
from rslos3d.sweep import find_sweeps
from rslos3d.synth.composite import CompositeConfig
from rslos3d.synth.composite_dataset import make_composite
from rslos3d.synth.noise import SENSOR_PROFILES
from rslos3d.testing import write_med7_sweep
from rslos3d.transforms import T_from_twist

REPO = Path(__file__).resolve().parents[1]
ASSETS = REPO.parent / "shared" / "assets"
YCB = ASSETS / "ycb"
DEV_OBJECTS = [str(YCB / n / "textured.obj") for n in ("apple", "banana", "foam_brick", "large_marker", "mug",
                                                       "scissors")] + ["dice", "spoon", "fork", "screwdriver"]
CHECK_OBJECTS = [str(YCB / n / "textured.obj") for n in ("bowl", "hammer", "mustard_bottle", "power_drill",
                                                         "spatula", "sponge")] + ["can", "marker", "brick", "plate"]
SETS = {
    "dev": [("med7", 0, DEV_OBJECTS), ("med7", 1, DEV_OBJECTS), ("med7", 2, DEV_OBJECTS),
            ("panda_far", 0, DEV_OBJECTS)],
    "check": [("med7", 10, CHECK_OBJECTS), ("med7", 11, CHECK_OBJECTS), ("panda_far", 10, CHECK_OBJECTS)],
}
"""(recording, composite seed, objects) of each set: the check sets share neither seeds nor objects with dev."""
PANDA_FAR_PROFILE = {
    "sweep_joints": ["panda_joint1", "panda_joint2", "panda_joint3", "panda_joint4", "panda_joint5", "panda_joint6"],
    "sweep_ranges": {"panda_joint1": [-0.8, 0.8], "panda_joint2": [-0.6, 0.6], "panda_joint3": [-0.8, 0.8],
                     "panda_joint4": [-2.4, -1.2], "panda_joint5": [-1.0, 1.0], "panda_joint6": [1.0, 2.6]},
    "stand_distance_m": 1.9, "stand_elevation_rad": 0.25}
"""The Panda's whole arm through 10 poses, seen from 1.9 m (the held-back semi-real set's distances)."""
PANDA_FAR_CAMERA_ERROR = (0.004, 0.3)
"""(m, deg) the panda_far camera file is put off by, in a fixed random direction (seed 7)."""

PANDA_D435_PROFILE = {**PANDA_FAR_PROFILE, "stand_distance_m": 1.75, "stand_azimuth_rad": -0.9,
                      "stand_elevation_rad": 0.35}
"""The Panda's whole arm through 10 poses seen from 1.75 m on the other side than panda_far (the hand 1.5-2 m away)."""
D435_COLOR_FX_PX = 920.0
"""The D435's colour camera at 1280x720, px (datasheet: RGB field of view 69 x 42 deg, so fx about 931, fy 938;
factory calibrations read 905-925): the registered depth is in this camera."""
D435_RECORDINGS = {"panda_d435": "realsense-d435", "panda_d435_filled": "realsense-d435-filled"}
"""The D435 recordings and their ``synth --sensor`` profile: the same scene, seed and poses, the second with hole
filling."""
D435_SEED, D435_CAMERA_ERROR_SEED = 31, 8
"""The D435 recordings' synth seed and the seed of their camera file's error direction (of PANDA_FAR_CAMERA_ERROR's
size)."""
RECORDINGS = ("med7", "panda_far", *D435_RECORDINGS)


def _ycb(*names: str) -> list[str]:
    return [str(YCB / n / "textured.obj") for n in names]


FAR_VARIANTS: dict[str, dict] = {
    "clear": {"touching_share": 0.0, "gap_clear_m": (0.02, 0.06)},
    "front": {"placement": "front", "front_max_m": 0.15},
    "small": {},
    "dark": {},
    "mixed": {},
}
"""``CompositeConfig`` overrides of each kind of far set: ``clear`` objects held 2-6 cm off the hand touching nothing;
``front`` between the hand and the camera (touching it or held 1-5 cm clear, as by default), started 15 cm out from the
hand's middle (held: from 50 cm out the objects ended 9-34 cm before the hand, outside the held-object sphere, and no
labeller could call them held); the others as by default.
Every far set also takes its recording's sensor profile as ``sensor_holes``."""
FAR_SETS = {
    "far_dev": [("panda_d435", 100, _ycb("apple", "banana") + ["marker", "screwdriver"], "clear"),
                ("panda_d435", 101, _ycb("mug", "foam_brick") + ["can"], "front"),
                ("panda_d435", 102, ["small_cube", "tiny_cube"], "small"),
                ("panda_d435", 103, ["dark_spoon", "black_knife"], "dark"),
                ("panda_d435_filled", 104, _ycb("banana") + ["small_cube", "black_knife", "can"], "mixed")],
    "far_check": [("panda_d435", 200, _ycb("bowl", "hammer") + ["brick", "fork"], "clear"),
                  ("panda_d435", 201, _ycb("mustard_bottle", "sponge") + ["plate"], "front"),
                  ("panda_d435", 202, ["small_ball", "bottle_cap"], "small"),
                  ("panda_d435", 203, ["black_pen", "steel_knife"], "dark"),
                  ("panda_d435_filled", 204, _ycb("hammer") + ["small_ball", "steel_knife", "plate"], "mixed")],
    "far_holdout": [("panda_d435", 300, _ycb("power_drill", "spatula"), "clear"),
                    ("panda_d435", 301, ["mug", "hammer"], "front"),
                    ("panda_d435", 302, ["nut", "eraser"], "small"),
                    ("panda_d435", 303, ["dark_fork", "steel_ruler"], "dark"),
                    ("panda_d435_filled", 304, _ycb("spatula") + ["nut", "dark_fork", "mug"], "mixed")],
}
"""(recording, composite seed, objects, kind) of the far sets (issue 33): far_dev is chosen on, far_check checks it
(other seeds, other objects), far_holdout is never tuned on (other seeds and objects again; the procedural mug and
hammer, not the YCB scans)."""
ALL_SETS = {**SETS, **FAR_SETS}


def recording(name: str, work: Path) -> Path:
    """The recorded arm sweep ``name`` (made once into ``work/recordings/<name>``)."""
    root = work / "recordings" / name
    if name == "med7":
        sweep = root / "sweeps" / "med7_real"
        if not (sweep / "sweep.json").exists():
            write_med7_sweep(ASSETS, root)
        return sweep
    sweep = root / "sweeps" / "arm_00"
    if (sweep / "sweep.json").exists():
        return sweep
    if name in D435_RECORDINGS:
        return _d435_recording(name, work)
    from rslos3d.synth.__main__ import main as synth_main

    profile = work / "recordings" / "panda_far_profile.json"
    profile.parent.mkdir(parents=True, exist_ok=True)
    profile.write_text(json.dumps(PANDA_FAR_PROFILE))
    if synth_main(["--out", str(root), "--robot", str(ASSETS / "robots" / "panda" / "panda.urdf"), "--profile",
                   str(profile), "--objects", "mug", "--frames", "10", "--arm-sweeps", "1", "--background-frames",
                   "1", "--size", "1280x720", "--sensor", "stereo", "--seed", "21", "--lighting", "side"]) != 0:
        raise SystemExit("could not render the panda_far recording")
    _put_camera_off(root / "calib" / "stand_camera.json", 7)
    return sweep


def _put_camera_off(camera_file: Path, seed: int) -> None:
    """The camera file's mount put ``PANDA_FAR_CAMERA_ERROR`` off in a random direction (``seed``): a real calibration
    is never exact."""
    rng = np.random.default_rng(seed)
    axis, direction = rng.normal(size=3), rng.normal(size=3)
    offset_m, angle_deg = PANDA_FAR_CAMERA_ERROR
    error = T_from_twist(np.concatenate([axis / np.linalg.norm(axis) * np.deg2rad(angle_deg),
                                         direction / np.linalg.norm(direction) * offset_m]))
    camera = read_camera(camera_file)
    write_camera(camera_file, replace(camera, T_link_camera=camera.T_link_camera @ error))


def _d435_recording(name: str, work: Path) -> Path:
    """A D435 recording (``D435_RECORDINGS``) rendered into ``work/recordings/<name>``, its camera file put off as
    panda_far's (another direction)."""
    from rslos3d.synth.__main__ import main as synth_main

    root = work / "recordings" / name
    profile = work / "recordings" / "panda_d435_profile.json"
    camera_template = work / "recordings" / "d435_color_1280x720.json"
    profile.parent.mkdir(parents=True, exist_ok=True)
    profile.write_text(json.dumps(PANDA_D435_PROFILE))
    camera_template.write_text(json.dumps({
        "format": "rslos3d.camera/1", "width": 1280, "height": 720,
        "K": [[D435_COLOR_FX_PX, 0.0, 639.5], [0.0, D435_COLOR_FX_PX, 359.5], [0.0, 0.0, 1.0]],
        "distortion": [0.0] * 5, "depth_unit_m": 0.001,
        "mount": {"link": "panda_link0", "T_link_camera": np.eye(4).tolist()}}))
    if synth_main(["--out", str(root), "--robot", str(ASSETS / "robots" / "panda" / "panda.urdf"), "--profile",
                   str(profile), "--camera", str(camera_template), "--objects", "mug", "--frames", "10",
                   "--arm-sweeps", "1", "--background-frames", "1", "--size", "1280x720", "--sensor",
                   D435_RECORDINGS[name], "--seed", str(D435_SEED)]) != 0:
        raise SystemExit(f"could not render the {name} recording")
    _put_camera_off(root / "calib" / "stand_camera.json", D435_CAMERA_ERROR_SEED)
    return root / "sweeps" / "arm_00"


def set_config(name: str, kind: str | None) -> CompositeConfig:
    """The composite config of a set: the defaults for the frozen dev / check sets (``kind`` None), else the far set
    kind's overrides (``FAR_VARIANTS``) with the recording's sensor profile's holes."""
    if kind is None:
        return CompositeConfig()
    return CompositeConfig(**FAR_VARIANTS[kind], sensor_holes=SENSOR_PROFILES[D435_RECORDINGS[name]])


def build_set(work: Path, name: str, seed: int, objects: list[str], kind: str | None = None) -> Path:
    """The composite dataset of one set under ``work/sets`` (made once; ``<recording>_s<seed>``, a far set's with its
    kind appended)."""
    label = f"{name}_s{seed}" if kind is None else f"{name}_s{seed}_{kind}"
    dataset = work / "sets" / label
    if not (dataset / "composite.json").exists():
        make_composite(recording(name, work), objects, dataset, seed, set_config(name, kind))
    return dataset


def run_set(work: Path, name: str, seed: int, objects: list[str], arm_mask: str, srns: dict[str, Path],
            kind: str | None = None) -> dict:
    """Composite, collect and score one set; returns its figures."""
    label = f"{name}_s{seed}" if kind is None else f"{name}_s{seed}_{kind}"
    out = work / "out" / label
    start = time.perf_counter()
    dataset = build_set(work, name, seed, objects, kind)
    composite_s = time.perf_counter() - start
    if out.exists():
        shutil.rmtree(out)
    config = CollectConfig(arm_mask=arm_mask, coco=None, view_page=False)
    sweeps = find_sweeps([dataset])
    start = time.perf_counter()
    srn = srns.get(name) if arm_mask == "srn" else None
    summary = collect(sweeps, out, config, srn_checkpoint=srn)
    collect_s = time.perf_counter() - start
    if arm_mask == "srn" and srn is None:
        srns[name] = out / "srn" / "srn.pt"
    evaluation2, evaluation1 = evaluate(out, sweeps), evaluate(out, sweeps, "pass1")
    pass2, pass1 = evaluation2["overall"], evaluation1["overall"]
    two, one = pass2["contract"], pass1["contract"]
    per_object = {k: {"pass1": one["per_object"][k]["iou"], "pass2": v["iou"]} for k, v in two["per_object"].items()}
    return {"set": label, "recording": name, "seed": seed, "objects": len(objects),
            "object_miou": two["object_miou"], "pass1_miou": one["object_miou"], "precision": two["object_precision"],
            "recall": two["object_recall"], "boundary_iou": two.get("object_boundary_iou"),
            "boundary_f": two.get("object_boundary_f"), "robot_iou": pass2.get("robot_miou_arm_sweeps"),
            "worst_pass2_minus_pass1": min(v["pass2"] - v["pass1"] for v in per_object.values()),
            "per_object": per_object, "composite_s": composite_s, "collect_s": collect_s,
            "srn": "trained" if srn is None and arm_mask == "srn" else (str(srn) if srn else arm_mask),
            "labelled": summary.labelled, "skipped": summary.skipped,
            "frames": frame_signals(out, evaluation2, evaluation1)}


def frame_signals(out: Path, evaluation2: dict, evaluation1: dict) -> list[dict]:
    """Per object frame with an object in gt: its IoU in both passes and the signals report.json gives without gt
    (pass 2's depth agreement, pass 1 / pass 2 agreement, unexplained pixels; the model check's silhouette IoU)."""
    report = json.loads((out / "report.json").read_text())
    rows = []
    for name, entry in evaluation2["sweeps"].items():
        if entry["kind"] != "object":
            continue
        outcomes = {o["id"]: o for o in report["sweeps"][name]["outcomes"]}
        first = {image["id"]: image for image in evaluation1["sweeps"][name]["images"]}
        for image in entry["images"]:
            if "object" not in image["contract"] or image["contract"]["object"]["gt_px"] == 0:
                continue  # no object pixel in gt: not scored
            outcome = outcomes.get(image["id"], {})
            pass2 = outcome.get("pass2") or {}
            rows.append({"sweep": name, "id": image["id"], "gt_px": image["contract"]["object"]["gt_px"],
                         "iou": image["contract"]["object"]["iou"],
                         "pass1_iou_gt": first[image["id"]]["contract"].get("object", {}).get("iou", 0.0),
                         "depth_agreement": pass2.get("depth_agreement"), "pass1_pass2_iou": pass2.get("pass1_iou"),
                         "unexplained_px": pass2.get("unexplained_px"), "object_px": outcome.get("object_px"),
                         "silhouette_iou": (outcome.get("model") or {}).get("silhouette_iou")})
    return rows


def sweep_signals(frames: list[dict]) -> dict[str, tuple[float | None, float]]:
    """Per sweep: (median pass 1 / pass 2 object IoU over its frames, its mean object IoU against gt)."""
    by_sweep: dict[str, list[dict]] = {}
    for frame in frames:
        by_sweep.setdefault(frame["sweep"], []).append(frame)
    out = {}
    for sweep, rows in by_sweep.items():
        agreements = [f["pass1_pass2_iou"] for f in rows if f["pass1_pass2_iou"] is not None]
        out[sweep] = (float(np.median(agreements)) if agreements else None, float(np.mean([f["iou"] for f in rows])))
    return out


def markdown(results: list[dict], sets: str, arm_mask: str) -> str:
    lines = [f"# Labels on real frames: the {sets} sets", "",
             f"`collect` defaults (arm mask: {arm_mask}); object mIoU by DESIGN.md's rule (every frame with an object "
             "pixel scored, a skipped frame 0).", "",
             "| set | objects | object mIoU (pass 2) | pass 1 | precision | recall | boundary IoU | boundary F | "
             "worst sweep pass 2 - pass 1 | robot IoU (arm sweep) | collect s |", "|" + "---|" * 11]
    fmt = lambda v: "–" if v is None else f"{v:.4f}"  # noqa: E731
    for r in results:
        robot = "–" if r["robot_iou"] is None else f"{r['robot_iou']:.3f}"
        lines.append(f"| {r['set']} | {r['objects']} | **{r['object_miou']:.4f}** | {r['pass1_miou']:.3f} | "
                     f"{r['precision']:.3f} | {r['recall']:.3f} | {fmt(r.get('boundary_iou'))} | "
                     f"{fmt(r.get('boundary_f'))} | {r['worst_pass2_minus_pass1']:+.3f} | {robot} | "
                     f"{r['collect_s']:.0f} |")
    if results:
        mean = lambda key: float(np.mean([r[key] for r in results]))  # noqa: E731
        lines.append(f"| mean of {len(results)} | | **{mean('object_miou'):.4f}** | {mean('pass1_miou'):.3f} | "
                     f"{mean('precision'):.3f} | {mean('recall'):.3f} | | | | | |")
    lines += ["", "Per object, pass 1 -> pass 2:", ""]
    for r in results:
        lines.append(f"- {r['set']}: " + ", ".join(f"{k} {v['pass1']:.2f} -> {v['pass2']:.2f}"
                                                  for k, v in r["per_object"].items()))
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--sets", choices=tuple(ALL_SETS), default="dev")
    parser.add_argument("--recordings", nargs="+", choices=RECORDINGS, default=RECORDINGS,
                        help="only the sets of these recordings (default: every recording of --sets)")
    parser.add_argument("--arm-mask", choices=ARM_MASKS, default="srn")
    parser.add_argument("--composite-only", action="store_true",
                        help="build the recordings and the sets' composite datasets under WORK/sets, then stop "
                             "(no collect, no scores)")
    args = parser.parse_args()
    if not ASSETS.is_dir():
        parser.error(f"{ASSETS} is missing (the real Med7 frames and the YCB meshes)")
    results, srns = [], {}
    for name, seed, objects, *kind in ALL_SETS[args.sets]:
        if name not in args.recordings:
            continue
        variant = kind[0] if kind else None
        print(f"== {name} seed {seed}{'' if variant is None else ' ' + variant} ({len(objects)} objects)", flush=True)
        if args.composite_only:
            start = time.perf_counter()
            print(f"   {build_set(args.work, name, seed, objects, variant)} ({time.perf_counter() - start:.0f} s)",
                  flush=True)
            continue
        result = run_set(args.work, name, seed, objects, args.arm_mask, srns, variant)
        print(f"   object mIoU {result['object_miou']:.3f} (pass 1 {result['pass1_miou']:.3f}), precision "
              f"{result['precision']:.3f}, recall {result['recall']:.3f}, {result['collect_s']:.0f} s", flush=True)
        results.append(result)
    if args.composite_only:
        return 0
    text = markdown(results, args.sets, args.arm_mask)
    suffix = "" if args.arm_mask == "srn" else f"_{args.arm_mask}"
    write_text_atomic(args.work / f"bench_real_{args.sets}{suffix}.md", text)
    write_json_atomic(args.work / f"bench_real_{args.sets}{suffix}.json", results)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
