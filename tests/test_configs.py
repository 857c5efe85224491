"""Stage configs validate themselves once, when built: a bad field fails naming the field, expected and got."""

from __future__ import annotations

import re
from dataclasses import fields, replace

import pytest

from rslos3d import collect
from rslos3d.browatzki import BrowatzkiConfig
from rslos3d.calib import main as calib_main
from rslos3d.calibration import CalibConfig
from rslos3d.contract import LABEL_BACKGROUND, LABEL_IGNORE, LABEL_OBJECT, LABEL_ROBOT, REFERENCE_WIDTH_PX
from rslos3d.errors import ConfigError
from rslos3d.foreground import SEGMENTERS, ForegroundConfig
from rslos3d.metrics import CLASSES
from rslos3d.objectmask import ObjectConfig
from rslos3d.pipeline import CollectConfig
from rslos3d.refine import REFINE_MODES, RefineConfig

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
    (BrowatzkiConfig, "inner_box_px", [0, -270, 270.5]),
    (BrowatzkiConfig, "outer_box_px", [270, 200]),  # not beyond the inner box: no ring to sample
    (BrowatzkiConfig, "likelihood_threshold", [0.0, -1e-15, INF]),
    (BrowatzkiConfig, "covariance_floor", [0.0, NAN]),
]

CASES = [pytest.param(config, name, value, id=f"{config.__name__}.{name}={value!r}")
         for config, name, values in BAD for value in values]


@pytest.mark.parametrize("config", [ForegroundConfig, RefineConfig, CalibConfig, ObjectConfig, BrowatzkiConfig])
def test_defaults_construct(config):
    default = config()
    assert replace(default) == default  # rebuilding (dataclasses.replace runs __post_init__ again) passes too


@pytest.mark.parametrize("config, name, value", CASES)
def test_a_bad_field_fails_naming_it(config, name, value):
    with pytest.raises(ConfigError,
                       match=rf"^{config.__name__}: field '{name}': expected .+, got {re.escape(repr(value))}$"):
        config(**{name: value})


def test_every_numeric_and_choice_field_is_validated():
    """Each field of the five configs is in ``BAD`` (switches, bools, are the only ones left out)."""
    covered = {(config, name) for config, name, _ in BAD}
    for config in (ForegroundConfig, RefineConfig, CalibConfig, ObjectConfig, BrowatzkiConfig):
        for f in fields(config):
            if not isinstance(getattr(config(), f.name), bool):
                assert (config, f.name) in covered, f"{config.__name__}.{f.name}"


def test_edge_values_that_stay_valid():
    ForegroundConfig(base_plane_margin_m=-10.0, grasp_offset_m=-0.05, axis_seed_points=0, seed_min_fraction=1.0)
    RefineConfig(grabcut_scale=1.0, open_px=0, crop_margin_px=0)
    CalibConfig(gate_start_m=0.015, silhouette_weight=0.0, min_silhouette_iou=1.0)
    ObjectConfig(open_px=0, min_object_px=0)
    BrowatzkiConfig(inner_box_px=10, outer_box_px=11)


def test_a_bad_segmenter_fails_once_when_the_collect_config_is_built():
    """Before: a CollectConfig with segmenter 'bogus' was built, then every frame failed ('failed', per frame)."""
    with pytest.raises(ConfigError, match=r"^ForegroundConfig: field 'segmenter': expected one of \('region', "
                                          r"'felzenszwalb'\), got 'bogus'$"):
        replace(CollectConfig(), foreground=replace(CollectConfig().foreground, segmenter="bogus"))
    with pytest.raises(ConfigError, match=r"^RefineConfig: field 'mode': expected one of"):
        CollectConfig(refine=RefineConfig(mode="bogus"))


def test_collect_cli_stops_before_any_frame(tmp_path, monkeypatch, capsys):
    """A segmenter the parser lets through but the config refuses: exit 2 with the field named, nothing written."""
    monkeypatch.setattr(collect, "SEGMENTERS", (*SEGMENTERS, "bogus"))
    out = tmp_path / "out"
    assert collect.main([str(tmp_path / "no_such_sweep"), "--out", str(out), "--segmenter", "bogus"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ForegroundConfig: field 'segmenter': expected one of") and err.count("\n") == 1
    assert not out.exists()


def test_cli_choices_are_the_config_tuples():
    parser = collect.build_parser()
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
