"""The predicted IoU (``rslos3d.quality``): the shipped model, the fit, a sweep's figure and the reasons to record
again, on hand-made signal tables."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from rslos3d import quality
from rslos3d.errors import InputError
from rslos3d.quality import FEATURES, QualityConfig, fit_model, predict_sweep, read_model
from rslos3d.report import FrameOutcome

NAMES = [f.name for f in FEATURES]


def _frame(i: int, object_px: int = 4000, agreement: float = 0.9, no_depth: float = 0.05, uncertain: float = 0.1,
           in_front: float = 0.0, depth_agreement: float = 0.9, status: str = "labelled",
           amodal_px: int | None = None) -> FrameOutcome:
    """An object frame's outcome as collect reports it (shares of ``object_px``)."""
    pass2 = {"pass1_iou": agreement, "depth_agreement": depth_agreement, "amodal_px": amodal_px or object_px,
             "unexplained_px": 0, "uncertain_px": int(uncertain * object_px), "no_depth_px": int(no_depth * object_px),
             "in_front_px": int(in_front * object_px), "object_depth_m": 1.0}
    labelled = status == "labelled"
    return FrameOutcome("object_x", f"{i:06d}", status, None if labelled else "why",
                        object_px=object_px if labelled else 0, pass2=pass2 if labelled else None,
                        model={"silhouette_iou": 0.9})


PASS2 = {"model_views": 16, "view_spread": 0.4}


def _sweep(**kwargs) -> list[FrameOutcome]:
    return [_frame(i, **kwargs) for i in range(16)]


@pytest.fixture(scope="module")
def model() -> quality.QualityModel:
    return read_model()


def test_the_shipped_model_reads_and_names_where_it_was_fitted(model):
    assert model.features == tuple(NAMES)
    assert model.provenance["fitted_on_sets"] and model.provenance["commit"]
    assert 0.5 <= model.coverage < 1 and model.frame_interval[0] < 0 < model.frame_interval[1]


@pytest.mark.parametrize("name, values, sign", [
    ("agreement", np.linspace(0, 1, 11), +1), ("object_px", np.geomspace(50, 50_000, 11).astype(int), +1),
    ("depth_agreement", np.linspace(0, 1, 11), +1), ("no_depth", np.linspace(0, 1, 11), -1),
    ("uncertain", np.linspace(0, 2, 11), -1), ("in_front", np.linspace(0, 1, 11), -1),
])
def test_the_prediction_is_monotone_where_it_must_be(model, name, values, sign):
    """More agreement, depth on the model or pixels never lowers a sweep's figure; more of it without depth, decided
    by colour or in front of the hand never raises it."""
    predicted = [predict_sweep(_sweep(**{name: v}), PASS2, 640, model).predicted_iou for v in values]
    assert np.all(sign * np.diff(predicted) >= -1e-6), (name, predicted)  # the shares are of whole pixels


def test_the_fit_holds_every_coefficient_to_its_sign():
    """A table where more pixels without depth go with better labels (a confound of one set) still fits a model
    that never rewards missing depth; a real relation (agreement) is recovered."""
    rng = np.random.default_rng(0)
    n = 400
    X = np.column_stack([rng.uniform(0, 1, n) if name in ("agreement", "no_depth_share") else rng.normal(0, 1, n)
                         for name in NAMES])
    a, nd = NAMES.index("agreement"), NAMES.index("no_depth_share")
    logit = -1.0 + 4.0 * X[:, a] + 1.5 * X[:, nd]  # the planted confound: more missing depth, better
    y = 1 / (1 + np.exp(-logit))
    sweeps = [f"s{i // 10}" for i in range(n)]
    sets = [f"set{i // 100}" for i in range(n)]
    fitted = fit_model(X, y, sweeps, sets)
    assert fitted.coefficients[nd] == 0.0
    assert fitted.coefficients[a] > 0.5
    assert np.corrcoef(fitted.predict(X), y)[0, 1] > 0.9


def test_the_fit_recovers_a_logistic_relation_and_its_intervals_cover():
    rng = np.random.default_rng(1)
    n = 1200
    X = rng.normal(0, 1, (n, len(NAMES)))
    a = NAMES.index("agreement")
    truth = 1 / (1 + np.exp(-(1.0 + 1.5 * X[:, a])))
    y = np.clip(truth + rng.normal(0, 0.05, n), 0, 1)
    fitted = fit_model(X, y, [f"s{i // 12}" for i in range(n)], [f"set{i // 200}" for i in range(n)], coverage=0.8)
    p = fitted.predict(X)
    assert np.abs(p - truth).mean() < 0.03
    low, high = fitted.interval(p).T
    assert 0.7 <= np.mean((y >= low) & (y <= high)) <= 0.9


def test_a_sweep_counts_skipped_frames_as_zero_and_leaves_out_frames_that_show_no_object(model):
    good = _sweep()
    base = predict_sweep(good, PASS2, 640, model).predicted_iou
    skipped = good[:12] + [_frame(i, status="skipped") for i in range(12, 16)]
    result = predict_sweep(skipped, PASS2, 640, model)
    assert result.frames["000013"].predicted_iou == 0.0 and result.frames["000013"].scored
    assert result.predicted_iou == pytest.approx(np.mean([result.frames[o.id].predicted_iou for o in skipped]))
    assert result.predicted_iou < base
    # A labelled frame with no object pixel (the arm hides it): not expected to be scored, not in the mean.
    empty = replace(_frame(99), object_px=0, pass2={**_frame(99).pass2, "amodal_px": 0})
    with_empty = predict_sweep(good + [empty], PASS2, 640, model)
    assert not with_empty.frames[empty.id].scored
    assert with_empty.predicted_iou == pytest.approx(base)


@pytest.mark.parametrize("poor, words", [
    ({"no_depth": 0.85}, "without depth"),
    ({"in_front": 0.9}, "in front of the hand"),
    ({"object_px": 60}, "too small"),
    ({"agreement": 0.1}, "disagree"),
])
def test_a_sweep_made_poor_on_purpose_is_listed_with_its_reason(model, poor, words):
    config = QualityConfig(re_record_below=1.0)  # every sweep listed: the reasons are what is tested
    result = predict_sweep(_sweep(**poor), PASS2, 640, model, config)
    assert any(words in reason for reason in result.reasons), result.reasons
    clean = predict_sweep(_sweep(), PASS2, 640, model, config)
    assert not any(words in reason for reason in clean.reasons), clean.reasons


def test_a_sweep_seen_from_one_direction_is_told_to_turn_the_wrist(model):
    config = QualityConfig(re_record_below=1.0)
    narrow = predict_sweep(_sweep(), {**PASS2, "view_spread": 0.0}, 640, model, config)
    wide = predict_sweep(_sweep(), PASS2, 640, model, config)
    assert narrow.predicted_iou <= wide.predicted_iou
    assert any("too few views" in r for r in narrow.reasons), narrow.reasons
    assert not any("too few views" in r for r in wide.reasons), wide.reasons


def test_a_broken_model_file_is_named(tmp_path):
    path = tmp_path / "quality_model.json"
    data = read_model().to_dict()
    path.write_text(json.dumps({**data, "coefficients": data["coefficients"][:-1]}))
    with pytest.raises(InputError, match="coefficients"):
        read_model(path)
    path.write_text("{")
    with pytest.raises(InputError, match="quality_model.json"):
        read_model(path)


def test_a_rendered_sweep_made_poor_on_purpose_is_told_why(tiny_dataset, tmp_path):
    """A synthetic object sweep whose object lost 70 % of its depth readings (``synth.poor``), labelled by collect:
    its reasons to record again say so; the same sweep untouched is not told that."""
    from rslos3d.pipeline import CollectConfig, collect
    from rslos3d.sweep import find_sweeps
    from rslos3d.synth.poor import make_poor

    dataset = tiny_dataset(8)
    poor = tmp_path / "poor"
    make_poor(dataset, poor, {"object_mug": "holes"})
    config = CollectConfig(arm_mask="model", coco=None, view_page=False,
                           quality=QualityConfig(re_record_below=1.0))  # every sweep's reasons listed
    reasons = {}
    for name, data in (("clean", dataset), ("poor", poor)):
        collect(find_sweeps([data]), tmp_path / name, config)
        reasons[name] = json.loads((tmp_path / name / "report.json").read_text())["sweeps"]["object_mug"]["re_record"]
    assert any("without depth" in r for r in reasons["poor"]), reasons
    assert not any("without depth" in r for r in reasons["clean"]), reasons
    # The source dataset is untouched (the copy's changed files are new files, the rest hard links).
    from rslos3d.imageio import read_depth_raw

    frame = sorted((dataset / "sweeps" / "object_mug" / "depth").glob("*.png"))[0]
    source, copy = read_depth_raw(frame), read_depth_raw(poor / "sweeps" / "object_mug" / "depth" / frame.name)
    assert (copy == 0).sum() > (source == 0).sum()
