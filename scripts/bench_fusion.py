"""Benchmark of the fusion stage on 20-view synthetic YCB sweeps, against Open3D's dense legacy TSDF.

    .venv/bin/python scripts/bench_fusion.py [DATASET] [--labels OUT] [--objects NAME ...] [--report DIR]

Without DATASET it renders ``--work/ycb_fusion``: every YCB object in ../shared/assets/ycb held
through a 20-frame sweep (``synth --frames 20 --arm-sweeps 0``). Each object sweep is fused from
its ground-truth object masks (the stage alone) and, with ``--labels OUT``, from a collect
output's labels (the whole pipeline). Side by side in the same run, the reference: Open3D's
legacy ``UniformTSDFVolume`` (the dense TSDF of Open3D's reconstruction system) over the same
masked frames, voxel and truncation. Prints per object precision / recall / F at 5 mm and
Chamfer against the true mesh, per-stage milliseconds per view, and the integration time ratio.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
YCB = REPO.parent / "shared" / "assets" / "ycb"

from rslos3d.clouds import cloud_scores, surface_truth, sweep_views  # noqa: E402
from rslos3d.fusion import FusionConfig, View, fuse_views, usable_mask, view_points  # noqa: E402
from rslos3d.imageio import write_json_atomic, write_text_atomic  # noqa: E402
from rslos3d.robot import RobotModel  # noqa: E402
from rslos3d.sweep import find_sweeps  # noqa: E402
from rslos3d.transforms import inv_T  # noqa: E402

REFERENCE_MARGIN_M = 0.02
"""The reference's dense cube spans the object's points plus this on every side."""


def reference_fusion(views: list[View], masks: list[np.ndarray], config: FusionConfig) -> tuple[np.ndarray, float]:
    """Open3D's legacy UniformTSDFVolume over the same masked views: (points (N, 3), ms per view integrating)."""
    import open3d as o3d

    points = np.concatenate([view_points(v, m)[0] for v, m in zip(views, masks)])
    low, high = points.min(0) - REFERENCE_MARGIN_M, points.max(0) + REFERENCE_MARGIN_M
    length = float((high - low).max())
    volume = o3d.pipelines.integration.UniformTSDFVolume(
        length=length, resolution=int(np.ceil(length / config.voxel_size_m)), sdf_trunc=config.trunc_m,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8, origin=low)
    start = time.perf_counter()
    for view, mask in zip(views, masks):
        camera = view.camera
        intrinsic = o3d.camera.PinholeCameraIntrinsic(camera.width, camera.height, camera.fx, camera.fy, camera.cx,
                                                      camera.cy)
        depth = np.where(mask, view.depth_m, 0).astype(np.float32)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(view.rgb)), o3d.geometry.Image(depth), depth_scale=1.0,
            depth_trunc=config.depth_max_m, convert_rgb_to_intensity=False)
        volume.integrate(rgbd, intrinsic, inv_T(view.T_gripper_camera))
    integrate_ms = 1000 * (time.perf_counter() - start) / len(views)
    return np.asarray(volume.extract_point_cloud().points), integrate_ms


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", nargs="?", type=Path, help="a synth dataset (default: render --work/ycb_fusion)")
    parser.add_argument("--labels", type=Path, help="a collect output of that dataset: also fuse its labels")
    parser.add_argument("--objects", nargs="*", help="object names to run (default: all)")
    parser.add_argument("--work", type=Path, default=Path("/tmp/rslos3d_bench_fusion"))
    parser.add_argument("--report", type=Path, help="folder for bench_fusion.md / .json")
    args = parser.parse_args(argv)
    dataset = args.dataset
    if dataset is None:
        dataset = args.work / "ycb_fusion"
        if not (dataset / "synth.json").exists():
            meshes = sorted(str(p) for p in YCB.glob("*/textured.obj"))
            subprocess.run([sys.executable, "-m", "rslos3d.synth", "--out", str(dataset), "--objects", *meshes,
                            "--frames", "20", "--arm-sweeps", "0", "--background-frames", "1"], check=True)
    sweeps = [s for s in find_sweeps([dataset]) if s.kind == "object"
              and (not args.objects or s.object in args.objects)]
    config = FusionConfig()
    sources = ["gt"] + (["labels"] if args.labels else [])
    rows, stage_ms, reference_ms = [], [], []
    for sweep in sweeps:
        robot = RobotModel(sweep.robot.urdf)
        truth = surface_truth(sweep, robot)
        for source in sources:
            views = [v for v in sweep_views(sweep, robot, args.labels or Path(), source, config.use_robot_model)
                     if isinstance(v, View)]
            fused, _ = fuse_views(views, config)
            if fused is None:
                rows.append({"object": sweep.object, "source": source, "method": "tsdf", "views": 0})
                continue
            stage_ms.append(fused.stage_ms)
            views = [v for v in views if v.key in fused.views]
            masks = [usable_mask(v, config) for v in views]
            clouds = {"tsdf": fused.tsdf_points_m, "points": fused.fused_points_m}
            clouds["reference"], ms = reference_fusion(views, masks, config)
            reference_ms.append(ms)
            for method, points in clouds.items():
                scores = cloud_scores(points, truth)
                rows.append({"object": sweep.object, "source": source, "method": method, "views": len(views),
                             **{f"{k}": scores["surface"][k]
                                for k in ("precision@5mm", "recall@5mm", "fscore@5mm", "chamfer_mm")},
                             "recall@5mm_observed": scores["observed"]["recall@5mm"],
                             "fscore@5mm_observed": scores["observed"]["fscore@5mm"]})
            print(f"{sweep.object:16s} {source:6s} " + "  ".join(
                f"{r['method']} F {r['fscore@5mm']:.3f} CD {r['chamfer_mm']:.2f}" for r in rows[-3:]), flush=True)
    lines = ["# bench_fusion", "", f"Dataset `{dataset}`; {len(sweeps)} object sweeps; FusionConfig defaults "
             f"(voxel {1000 * config.voxel_size_m:g} mm, truncation {1000 * config.trunc_m:g} mm).", "",
             "| object | masks | method | views | P@5mm | R@5mm | F@5mm | Chamfer mm | R@5mm observed | "
             "F@5mm observed |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "fscore@5mm" not in r:
            lines.append(f"| {r['object']} | {r['source']} | – | {r['views']} | "
                         f"fewer than {config.min_views} usable views | | | | | |")
            continue
        lines.append(f"| {r['object']} | {r['source']} | {r['method']} | {r['views']} | {r['precision@5mm']:.3f} | "
                     f"{r['recall@5mm']:.3f} | {r['fscore@5mm']:.3f} | {r['chamfer_mm']:.2f} | "
                     f"{r['recall@5mm_observed']:.3f} | {r['fscore@5mm_observed']:.3f} |")
    lines += ["", "| masks | method | objects | mean P@5mm | mean R@5mm | mean F@5mm | mean Chamfer mm | "
              "objects P≥0.90 | objects F≥0.80 | objects Chamfer≤3mm |", "|---|---|---|---|---|---|---|---|---|---|"]
    for source in sources:
        for method in ("tsdf", "points", "reference"):
            group = [r for r in rows if r["source"] == source and r["method"] == method and "fscore@5mm" in r]
            if not group:
                continue
            mean = lambda key, group=group: np.mean([r[key] for r in group])  # noqa: E731
            lines.append(f"| {source} | {method} | {len(group)} | {mean('precision@5mm'):.3f} | "
                         f"{mean('recall@5mm'):.3f} | {mean('fscore@5mm'):.3f} | {mean('chamfer_mm'):.2f} | "
                         f"{sum(r['precision@5mm'] >= 0.9 for r in group)} | "
                         f"{sum(r['fscore@5mm'] >= 0.8 for r in group)} | {sum(r['chamfer_mm'] <= 3 for r in group)} |")
    ours = {k: float(np.mean([t[k] for t in stage_ms])) for k in stage_ms[0]} if stage_ms else {}
    reference = float(np.mean(reference_ms)) if reference_ms else float("nan")
    lines += ["", "Milliseconds per view (mean over sweeps): " + ", ".join(f"{k} {v:.1f}" for k, v in ours.items()),
              f"Integration: ours (VoxelBlockGrid) {ours.get('integrate', float('nan')):.1f} ms/view, reference "
              f"(UniformTSDFVolume) {reference:.1f} ms/view, ratio reference/ours "
              f"{reference / ours.get('integrate', float('nan')):.1f}x."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.report:
        write_text_atomic(args.report / "bench_fusion.md", text)
        write_json_atomic(args.report / "bench_fusion.json",
                          {"rows": rows, "stage_ms": ours, "reference_integrate_ms": reference})
    return 0


if __name__ == "__main__":
    sys.exit(main())
