"""Stage configs validate themselves once, when built: a bad field fails naming the field, expected and got."""

from __future__ import annotations

import re
from dataclasses import fields, replace

import pytest

from rslos3d import collect, collect_cli
from rslos3d.bop import BopConfig
from rslos3d.browatzki import BrowatzkiConfig
from rslos3d.calib import main as calib_main
from rslos3d.calibration import CalibConfig
from rslos3d.coco import CocoConfig
from rslos3d.contract import LABEL_BACKGROUND, LABEL_IGNORE, LABEL_OBJECT, LABEL_ROBOT, REFERENCE_WIDTH_PX
from rslos3d.copy_paste import CopyPasteConfig
from rslos3d.engines import EngineConfig
from rslos3d.errors import ConfigError
from rslos3d.foreground import SEGMENTERS, ForegroundConfig
from rslos3d.fusion import FusionConfig
from rslos3d.maskrcnn import FinetuneConfig
from rslos3d.metrics import CLASSES
from rslos3d.no_reading import NoReadingConfig
from rslos3d.objectmask import ObjectConfig
from rslos3d.pipeline import CollectConfig
from rslos3d.refine import REFINE_MODES, RefineConfig
from rslos3d.relabel import RelabelConfig
from rslos3d.robot_check import ModelCheckConfig
from rslos3d.srn.augment import AugmentConfig
from rslos3d.srn.train import TrainConfig
from rslos3d.static_scene import StaticSceneConfig
from rslos3d.time_offset import TimeOffsetConfig

NAN, INF = float("nan"), float("inf")

#: (config, field, bad values): every validated field with values outside its range or of the wrong kind.
BAD = [
    (ForegroundConfig, "segmenter", ["bogus", "Region", None]),
    (ForegroundConfig, "lambda_m", [0.0, -0.2, NAN, INF, "0.2"]),
    (ForegroundConfig, "axis_seed_points", [-1, 2.5]),
    (ForegroundConfig, "seed_window_px", [0, 7.0]),
    (ForegroundConfig, "seed_min_fraction", [-0.1, 1.5, NAN]),
    (ForegroundConfig, "link_radius_default_m", [0.0, -1.0]),
    (ForegroundConfig, "link_radius_margin_m", [-0.001, INF]),
    (ForegroundConfig, "link_radius_percentile", [-1.0, 100.5]),
    (ForegroundConfig, "held_object_radius_m", [0.0, NAN]),
    (ForegroundConfig, "grasp_offset_m", [NAN, -INF]),
    (ForegroundConfig, "grasp_seed_radius_m", [-0.01]),
    (ForegroundConfig, "mesh_seed_margin_m", [-0.02, NAN]),
    (ForegroundConfig, "grasp_seed_reach_m", [-0.25]),
    (ForegroundConfig, "base_plane_margin_m", [INF, None]),
    (ForegroundConfig, "grow_step_base_m", [-0.006]),
    (ForegroundConfig, "grow_step_footprints", [-7.0, NAN]),
    (ForegroundConfig, "felzenszwalb_sigma", [-0.5]),
    (ForegroundConfig, "felzenszwalb_k", [0.0, -800.0]),
    (ForegroundConfig, "felzenszwalb_min_size_px", [-1, 50.5]),
    (RefineConfig, "mode", ["paper", ""]),
    (RefineConfig, "open_px", [-1, 8.5]),
    (RefineConfig, "erode_px", [-10]),
    (RefineConfig, "dilate_px", [-75, NAN]),
    (RefineConfig, "grabcut_iterations", [0, 8.0]),
    (RefineConfig, "crop_margin_px", [-20]),
    (RefineConfig, "grabcut_scale", [0.0, -0.5, 1.5, NAN]),
    (RefineConfig, "grabcut_min_width_px", [-48]),
    (RefineConfig, "grabcut_fit_width_px", [-640, 640.5]),
    (RefineConfig, "depth_background_margin_m", [-0.05, INF]),
    (RefineConfig, "gate_band_px", [-9]),
    (RefineConfig, "held_band_px", [-41, True]),
    (CalibConfig, "max_translation_mm", [-5.0, NAN]),
    (CalibConfig, "max_rotation_deg", [-0.5, INF]),
    (CalibConfig, "min_silhouette_iou", [-0.1, 1.1]),
    (CalibConfig, "icp_iterations", [0, 30.0]),
    (CalibConfig, "refine_iterations", [0]),
    (CalibConfig, "gate_start_m", [0.01, NAN]),  # below gate_end_m (0.015): the gate shrinks from start to end
    (CalibConfig, "gate_end_m", [0.0, -0.015]),
    (CalibConfig, "tukey_c", [0.0]),
    (CalibConfig, "max_points_per_frame", [0, 3000.5]),
    (CalibConfig, "residual_band_m", [0.0]),
    (CalibConfig, "robot_match_m", [-0.02]),
    (CalibConfig, "silhouette_weight", [-1.0, NAN]),
    (CalibConfig, "outline_rounds", [0]),
    (CalibConfig, "border_px", [-2]),
    (CalibConfig, "convergence_step_mm", [-0.01]),
    (CalibConfig, "apply_min_iou_gain", [1.5, NAN]),
    (CalibConfig, "apply_min_improved_share", [-0.1, 1.01]),
    (CalibConfig, "apply_min_frames", [1, 4.5]),  # a held-out split needs two frames at least
    (ObjectConfig, "open_px", [-3, 3.5]),
    (ObjectConfig, "min_object_px", [-50]),
    (ObjectConfig, "model_occluder_margin_m", [-0.02, NAN]),
    (ObjectConfig, "occluder_quantile", [-0.1, 1.5, NAN]),
    (ObjectConfig, "occluder_min_m", [-0.004, NAN]),
    (ObjectConfig, "occluder_min_readings", [0, 200.5]),
    (StaticSceneConfig, "max_camera_motion_m", [-0.002, NAN]),
    (StaticSceneConfig, "max_camera_motion_deg", [-0.2, INF]),
    (StaticSceneConfig, "min_frames", [0, 3.5]),
    (StaticSceneConfig, "robot_margin_px", [-4, 1.5]),
    (StaticSceneConfig, "change_min_level", [-30.0, NAN]),
    (StaticSceneConfig, "noise_sigmas", [-4.0, NAN]),
    (StaticSceneConfig, "shadow_chroma", [-0.03, NAN]),
    (StaticSceneConfig, "shadow_ratio", [(0.9, 0.5), (-0.1, 0.9), (0.35, 1.5)]),
    (NoReadingConfig, "outline_close_px", [-1, 2.5]),
    (NoReadingConfig, "outline_band_px", [-0.5, NAN]),
    (NoReadingConfig, "background_ring_px", [-12, 1.5]),
    (NoReadingConfig, "colour_odds", [0.0, -1.0, NAN]),
    (NoReadingConfig, "min_samples_px", [-10]),
    (RelabelConfig, "zorder_sigmas", [-1.0, NAN]),
    (RelabelConfig, "zorder_min_m", [-0.005, NAN]),
    (RelabelConfig, "sigma_min_px", [-1, 2.5]),
    (RelabelConfig, "grabcut_working_width_px", [-640, 320.5]),
    (RelabelConfig, "grabcut_full_resolution_below_px", [-48, NAN]),
    (BrowatzkiConfig, "inner_box_px", [0, -270, 270.5]),
    (BrowatzkiConfig, "outer_box_px", [270, 200]),  # not beyond the inner box: no ring to sample
    (BrowatzkiConfig, "likelihood_threshold", [0.0, -1e-15, INF]),
    (BrowatzkiConfig, "covariance_floor", [0.0, NAN]),
    (EngineConfig, "engine", ["dask", "Local", None]),
    (EngineConfig, "workers", [0, -2, 2.5, None]),
    (EngineConfig, "threads_per_worker", [0, -1, 1.5]),
    (FusionConfig, "cloud_source", ["mesh", "TSDF"]),
    (FusionConfig, "voxel_size_m", [0.0, -0.001, NAN, INF]),
    (FusionConfig, "point_voxel_m", [0.0, -0.0015]),
    (FusionConfig, "trunc_voxels", [0.0, NAN, "6"]),
    (RelabelConfig, "carve_voxel_footprints", [-1, -0.5, NAN]),
    (RelabelConfig, "surface_margin_m", [0.0, -0.01]),
    (RelabelConfig, "free_margin_m", [0.0, NAN]),
    (RelabelConfig, "carve_voxel_m", [0.0, INF]),
    (RelabelConfig, "occluder_margin_m", [0.0]),
    (RelabelConfig, "see_through_margin_m", [-0.03]),
    (RelabelConfig, "band_depth_margin_m", [0.0, None]),
    (RelabelConfig, "free_space_step_footprints", [0.0, -1.0]),
    (RelabelConfig, "no_depth_max_share", [-0.1, NAN]),  # no upper bound: above 1 never stops the extension
    (RelabelConfig, "carve_min_agreement", [-0.1, 1.5, NAN]),
    (RelabelConfig, "carve_min_views", [0, 2.5]),
    (RelabelConfig, "grabcut_iterations", [0, 4.0]),
    (RelabelConfig, "free_space_views", [-1, 12.5]),
    (RelabelConfig, "band_px", [-1, 4.5]),
    (RelabelConfig, "carve_pass1_robot", ["sometimes", None]),
    (RelabelConfig, "model_source", ["everything", "Object"]),
    (ModelCheckConfig, "tolerance_px", [-1.0, NAN]),
    (ModelCheckConfig, "attached_reach_px", [-1.0, 0.5, INF]),  # 0.5: below tolerance_px (1)
    (ModelCheckConfig, "agree_margin_m", [-0.02, INF]),
    (ModelCheckConfig, "occluder_margin_m", [-0.01]),
    (ModelCheckConfig, "drift_iou_drop", [-0.1, NAN]),
    (ModelCheckConfig, "drift_depth_m", [-0.015]),
    (ModelCheckConfig, "halo_search_px", [-1, 16.5]),
    (ModelCheckConfig, "min_attached_px", [0, 40.5]),
    (ModelCheckConfig, "render_margin_px", [-1, 32.5]),
    (TimeOffsetConfig, "window_s", [0.0, -0.15, NAN]),
    (TimeOffsetConfig, "coarse_step_s", [0.0, 0.001, 0.2]),  # not in [fine_step_s, window_s] = [0.005, 0.15]
    (TimeOffsetConfig, "fine_step_s", [0.0, -0.005, INF]),
    (TimeOffsetConfig, "max_frames", [0, 12.5]),
    (TimeOffsetConfig, "rounds", [0, None]),
    (TimeOffsetConfig, "min_gain", [-0.001, NAN]),
    (TrainConfig, "epochs", [0, 12.5]),
    (TrainConfig, "samples_per_epoch", [0, -256]),
    (TrainConfig, "batch_size", [0, 8.0]),
    (TrainConfig, "input_width_px", [0, "320"]),
    (TrainConfig, "fcn_width", [0, NAN]),
    (AugmentConfig, "mode", ["everything", "FG", None]),
    (CollectConfig, "method", ["paper", None]),
    (CollectConfig, "arm_mask", ["urdf"]),
    (CollectConfig, "passes", [0, 3, "2"]),
    (CollectConfig, "calibrate", ["on", None]),
    (CollectConfig, "time_offset", [NAN, INF, "soon", None, True]),
    (CollectConfig, "overlays_per_sweep", [-1, 2.5]),
    (CollectConfig, "joint_limit_tolerance", [-1e-3, NAN]),
    (CollectConfig, "min_foreground_px", [-1, INF]),
    (CollectConfig, "max_foreground_fraction", [0.0, 1.01, NAN]),
    (BopConfig, "split", ["val", None]),
    (BopConfig, "min_pose_iou", [-0.1, 1.5, NAN]),
    (BopConfig, "occluder_margin_m", [0.0, -0.02, INF]),
    (BopConfig, "residual_band_m", [0.0, NAN]),
    (BopConfig, "sheet_frames", [0, 16.5, True]),
    (BopConfig, "close_px", [-1, 5.0]),
    (CocoConfig, "mask_format", ["bitmap", None]),
    (CocoConfig, "holes", ["keep"]),
    (CocoConfig, "split_by", ["object"]),
    (CocoConfig, "images", ["move"]),
    (CocoConfig, "source", ["pass2", None]),
    (CocoConfig, "val_fraction", [-0.1, 1.0, NAN, INF, True, "0.2"]),  # [0, 1): all val leaves nothing to train on
    (CocoConfig, "fill_holes_below_px", [-1.0, NAN]),
    (CocoConfig, "min_area_px", [-1, INF, None]),
    (CopyPasteConfig, "crop_px", [4, 15, 64.0, NAN]),
    (CopyPasteConfig, "paste_max", [-1, 2.5]),
    (CopyPasteConfig, "paste_scale_range", [(2.0, 1.0), (0.0, 1.0), (0.5, INF), (NAN, 1.0), (1.0,), 1.0]),
    (CopyPasteConfig, "min_visible_fraction", [-0.1, 1.5, NAN]),
    (FinetuneConfig, "backbone", ["resnet101", None]),
    (FinetuneConfig, "epochs", [0, 2.5]),
    (FinetuneConfig, "batch_size", [0, None]),
    (FinetuneConfig, "min_size_px", [0, 480.0]),
    (FinetuneConfig, "max_size_px", [-640, True]),
    (FinetuneConfig, "lr", [0.0, -1e-3, NAN, INF]),
    (FinetuneConfig, "optimizer", ["adam"]),
    (FinetuneConfig, "norm", ["layer", None]),
    (FinetuneConfig, "image_scale", [0.0, -0.5, 4.5, NAN]),
    (FinetuneConfig, "fpn_channels", [4, 48, 64.0]),  # 48: not a multiple of GroupNorm's 32 groups (norm 'auto')
    (FinetuneConfig, "box_head_dim", [4, 1024.5]),
    (FinetuneConfig, "anchor_sizes_px", [(8, 16), (0, 16, 32, 64, 128), (8, 16, 32, 64, NAN),
                                         (True, 16, 32, 64, 128), 32]),
]

CASES = [pytest.param(config, name, value, id=f"{config.__name__}.{name}={value!r}")
         for config, name, values in BAD for value in values]


@pytest.mark.parametrize("config", [ForegroundConfig, RefineConfig, CalibConfig, ObjectConfig, BrowatzkiConfig,
                                    EngineConfig, FusionConfig, RelabelConfig, ModelCheckConfig, TimeOffsetConfig,
                                    TrainConfig, AugmentConfig, CollectConfig, BopConfig, CocoConfig,
                                    CopyPasteConfig, FinetuneConfig])
def test_defaults_construct(config):
    default = config()
    assert replace(default) == default  # rebuilding (dataclasses.replace runs __post_init__ again) passes too


@pytest.mark.parametrize("config, name, value", CASES)
def test_a_bad_field_fails_naming_it(config, name, value):
    with pytest.raises(ConfigError,
                       match=rf"^{config.__name__}: field '{name}': expected .+, got {re.escape(repr(value))}$"):
        config(**{name: value})


def test_every_numeric_and_choice_field_is_validated():
    """Each field of the six configs is in ``BAD`` (switches, bools, and nested configs, checked as their own class,
    are the only ones left out)."""
    covered = {(config, name) for config, name, _ in BAD}
    for config in (ForegroundConfig, RefineConfig, CalibConfig, ObjectConfig, BrowatzkiConfig, NoReadingConfig):
        for f in fields(config):
            if not isinstance(getattr(config(), f.name), (bool, NoReadingConfig)):
                assert (config, f.name) in covered, f"{config.__name__}.{f.name}"


def test_edge_values_that_stay_valid():
    ForegroundConfig(base_plane_margin_m=-10.0, grasp_offset_m=-0.05, axis_seed_points=0, seed_min_fraction=1.0)
    RefineConfig(grabcut_scale=1.0, open_px=0, crop_margin_px=0)
    CalibConfig(gate_start_m=0.015, silhouette_weight=0.0, min_silhouette_iou=1.0)
    ObjectConfig(open_px=0, min_object_px=0)
    BrowatzkiConfig(inner_box_px=10, outer_box_px=11)
    EngineConfig(workers=1)
    FusionConfig(voxel_size_m=1e-6, point_voxel_m=1e-6, trunc_voxels=0.5)
    RelabelConfig(carve_voxel_footprints=0.0, no_depth_max_share=0.0, carve_min_agreement=1.0, carve_min_views=1,
                  grabcut_iterations=1, free_space_views=0, band_px=0)
    RelabelConfig(no_depth_max_share=100.0, carve_min_agreement=0.0)
    ModelCheckConfig(tolerance_px=0.0, attached_reach_px=0.0, agree_margin_m=0.0, occluder_margin_m=0.0,
                     drift_iou_drop=0.0, drift_depth_m=0.0, halo_search_px=0, min_attached_px=1, render_margin_px=0)
    ModelCheckConfig(tolerance_px=5.0, attached_reach_px=5.0)
    TimeOffsetConfig(window_s=0.1, coarse_step_s=0.1, fine_step_s=0.1, max_frames=1, rounds=1, min_gain=0.0)
    TrainConfig(epochs=1, samples_per_epoch=1, batch_size=1, input_width_px=1, fcn_width=1)
    CollectConfig(passes=1, time_offset=-0.05)
    CollectConfig(time_offset="auto")
    CollectConfig(overlays_per_sweep=0, joint_limit_tolerance=0, min_foreground_px=0, max_foreground_fraction=1.0)
    EngineConfig(threads_per_worker=None)
    EngineConfig(threads_per_worker=1)
    BopConfig(min_pose_iou=0.0, occluder_margin_m=1e-6, residual_band_m=1e-6, sheet_frames=1, close_px=0)
    BopConfig(min_pose_iou=1.0)
    CocoConfig(val_fraction=0.0, fill_holes_below_px=0.0, min_area_px=0)
    CocoConfig(val_fraction=0.999, fill_holes_below_px=100, min_area_px=100.5)
    CopyPasteConfig(crop_px=16, paste_max=0, paste_scale_range=(1.0, 1.0), min_visible_fraction=0.0)
    CopyPasteConfig(crop_px=None, paste_scale_range=(1e-3, 100), min_visible_fraction=1.0)
    FinetuneConfig(epochs=1, batch_size=1, min_size_px=1, max_size_px=1, lr=1e-9, image_scale=4.0, fpn_channels=8,
                   box_head_dim=8, norm="frozen-bn")
    FinetuneConfig(image_scale=1e-3, fpn_channels=32, anchor_sizes_px=(1, 2.5, 3, 4, 5))
    FinetuneConfig(image_scale=None)


MESSAGES = [
    (EngineConfig, {"workers": 0}, "EngineConfig: field 'workers': expected an integer >= 1, got 0"),
    (FusionConfig, {"voxel_size_m": 0.0}, "FusionConfig: field 'voxel_size_m': expected a finite number > 0, got 0.0"),
    (RelabelConfig, {"carve_min_agreement": 1.5},
     "RelabelConfig: field 'carve_min_agreement': expected a finite number in [0, 1], got 1.5"),
    (RelabelConfig, {"band_px": -1}, "RelabelConfig: field 'band_px': expected an integer >= 0, got -1"),
    (ModelCheckConfig, {"tolerance_px": 5.0, "attached_reach_px": 2.0},
     "ModelCheckConfig: field 'attached_reach_px': expected a finite number >= tolerance_px (5), got 2.0"),
    (TimeOffsetConfig, {"window_s": 0.02},  # the window shrunk below the coarse step: the step named, its bounds too
     "TimeOffsetConfig: field 'coarse_step_s': expected a finite number in [fine_step_s, window_s] ([0.005, 0.02]), "
     "got 0.025"),
    (TimeOffsetConfig, {"fine_step_s": 0.05},
     "TimeOffsetConfig: field 'coarse_step_s': expected a finite number in [fine_step_s, window_s] ([0.05, 0.15]), "
     "got 0.025"),
    (TrainConfig, {"batch_size": 0}, "TrainConfig: field 'batch_size': expected an integer >= 1, got 0"),
    (CollectConfig, {"passes": 3}, "CollectConfig: field 'passes': expected one of (1, 2), got 3"),
    (CollectConfig, {"time_offset": "soon"},
     "CollectConfig: field 'time_offset': expected 'auto' or a number of seconds, got 'soon'"),
    (BopConfig, {"min_pose_iou": 1.5}, "BopConfig: field 'min_pose_iou': expected a finite number in [0, 1], got 1.5"),
    (BopConfig, {"occluder_margin_m": 0.0},
     "BopConfig: field 'occluder_margin_m': expected a finite number > 0, got 0.0"),
    (BopConfig, {"sheet_frames": 0}, "BopConfig: field 'sheet_frames': expected an integer >= 1, got 0"),
    (BopConfig, {"close_px": -1}, "BopConfig: field 'close_px': expected an integer >= 0, got -1"),
    (CocoConfig, {"mask_format": "bitmap"},
     "CocoConfig: field 'mask_format': expected one of ('polygon', 'rle'), got 'bitmap'"),
    (CocoConfig, {"val_fraction": 1.0},
     "CocoConfig: field 'val_fraction': expected a finite number in [0, 1), got 1.0"),
    (CocoConfig, {"min_area_px": -1}, "CocoConfig: field 'min_area_px': expected a finite number >= 0, got -1"),
    (CopyPasteConfig, {"crop_px": 8}, "CopyPasteConfig: field 'crop_px': expected an integer >= 16, got 8"),
    (CopyPasteConfig, {"paste_max": -1}, "CopyPasteConfig: field 'paste_max': expected an integer >= 0, got -1"),
    (CopyPasteConfig, {"paste_scale_range": (2.0, 1.0)},
     "CopyPasteConfig: field 'paste_scale_range': expected a pair (low, high) of finite numbers with 0 < low <= high, "
     "got (2.0, 1.0)"),
    (CopyPasteConfig, {"min_visible_fraction": 1.5},
     "CopyPasteConfig: field 'min_visible_fraction': expected a finite number in [0, 1], got 1.5"),
    (FinetuneConfig, {"epochs": 0}, "FinetuneConfig: field 'epochs': expected an integer >= 1, got 0"),
    (FinetuneConfig, {"lr": 0.0}, "FinetuneConfig: field 'lr': expected a finite number > 0, got 0.0"),
    (FinetuneConfig, {"image_scale": 4.5},
     "FinetuneConfig: field 'image_scale': expected a finite number in (0, 4], got 4.5"),
    (FinetuneConfig, {"box_head_dim": 4}, "FinetuneConfig: field 'box_head_dim': expected an integer >= 8, got 4"),
    (FinetuneConfig, {"fpn_channels": 48},  # a relation of two fields: the other one named, with its value
     "FinetuneConfig: field 'fpn_channels': expected an integer multiple of 32 with norm 'auto' (GroupNorm's groups), "
     "got 48"),
    (FinetuneConfig, {"anchor_sizes_px": (8, 16)},
     "FinetuneConfig: field 'anchor_sizes_px': expected 5 finite numbers > 0 (one per FPN level), got (8, 16)"),
]


@pytest.mark.parametrize("config, values, expected", MESSAGES,
                         ids=[f"{config.__name__}.{'+'.join(values)}" for config, values, _ in MESSAGES])
def test_messages_say_what_was_expected(config, values, expected):
    """Open and closed bounds, integers, and relations between two fields (the bound field named)."""
    with pytest.raises(ConfigError) as error:
        config(**values)
    assert str(error.value) == expected


def test_a_bad_segmenter_fails_once_when_the_collect_config_is_built():
    """Before: a CollectConfig with segmenter 'bogus' was built, then every frame failed ('failed', per frame)."""
    with pytest.raises(ConfigError, match=r"^ForegroundConfig: field 'segmenter': expected one of \('region', "
                                          r"'felzenszwalb'\), got 'bogus'$"):
        replace(CollectConfig(), foreground=replace(CollectConfig().foreground, segmenter="bogus"))
    with pytest.raises(ConfigError, match=r"^RefineConfig: field 'mode': expected one of"):
        CollectConfig(refine=RefineConfig(mode="bogus"))


def test_collect_cli_stops_before_any_frame(tmp_path, monkeypatch, capsys):
    """A segmenter the parser lets through but the config refuses: exit 2 with the field named, nothing written."""
    monkeypatch.setattr(collect_cli, "SEGMENTERS", (*SEGMENTERS, "bogus"))
    out = tmp_path / "out"
    assert collect.main([str(tmp_path / "no_such_sweep"), "--out", str(out), "--segmenter", "bogus"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ForegroundConfig: field 'segmenter': expected one of") and err.count("\n") == 1
    assert not out.exists()  # the lock collect took made it, and went with it


def test_cli_choices_are_the_config_tuples():
    parser = collect_cli.build_parser()
    choices = {a.dest: a.choices for a in parser._actions if a.choices is not None}
    assert choices["segmenter"] is SEGMENTERS and choices["refine"] is REFINE_MODES
    with pytest.raises(SystemExit):
        parser.parse_args(["--out", "x", "--segmenter", "bogus"])


def test_calib_cli_refuses_a_bad_threshold(tmp_path, capsys):
    assert calib_main(["check", str(tmp_path / "no_such_sweep"), "--out", str(tmp_path / "r"),
                       "--max-translation-mm", "-1"]) == 2
    assert capsys.readouterr().err.startswith("error: CalibConfig: field 'max_translation_mm': expected a finite "
                                              "number >= 0, got -1.0")
    assert not (tmp_path / "r").exists()


def test_contract_values():
    """DESIGN.md's data contract: 0 background, 1 robot, 2 object, 255 ignore; the metrics' classes are built on
    them."""
    assert (LABEL_BACKGROUND, LABEL_ROBOT, LABEL_OBJECT, LABEL_IGNORE, REFERENCE_WIDTH_PX) == (0, 1, 2, 255, 640)
    assert CLASSES == {"robot": (1,), "object": (2,), "foreground": (1, 2)}
