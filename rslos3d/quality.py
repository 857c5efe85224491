"""Stage (after pass 2): how good the labels are without ground truth — a predicted IoU per frame and per sweep.

A user's recording has no ``gt/``. What a sweep says of itself does: whether pass 1 (each frame on its own) and pass 2
(the sweep's model) agree on the object, whether the depth readings lie on the model, how much of the object no
reading covers, how much of its outline colour alone decided, whether it sits in front of the hand, how large it is in
the image, how widely the views look at it. ``QualityModel`` maps those signals (``frame_features``) to the object IoU
DESIGN.md would score: a logistic regression, one documented formula,

    predicted IoU = 1 / (1 + exp(-(b0 + sum_i b_i (x_i - mean_i) / scale_i)))

whose coefficients are fitted (``fit_model``: soft-target cross-entropy, each sweep weighted equally, a small ridge,
the sign of every coefficient held to what its signal must mean, ``FEATURES``) on development sets only and shipped
in ``rslos3d/data/quality_model.json`` with the sets and the commit it was fitted on (``scripts/bench_quality.py``).
A skipped frame is predicted 0, as DESIGN.md scores it; a labelled frame whose labels hold no object is not expected
to be scored (its gt likely shows none: the arm hides it) and is left out of the sweep's mean, which is the sweep's
figure (``predict_sweep``). The intervals come from the residuals the fit made on sets it had not seen
(leave one set out), scaled by sqrt(p (1 - p)) + ``INTERVAL_FLOOR``: ``coverage`` says how many truths they held.

``re_record_reasons`` says why a sweep predicted low is: each signal's pull on the sweep's figure (its coefficient
times its distance from what the development sets' good sweeps showed), the strongest named in words a person can act
on (too few directions, mostly without depth, in front of the hand, too small at that distance).

Pure functions over report entries (``report.FrameOutcome``); nothing here reads labels or images.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .contract import REFERENCE_WIDTH_PX
from .errors import InputError
from .report import FrameOutcome

MODEL_FILE = Path(__file__).with_name("data") / "quality_model.json"
"""The fitted predictor shipped in the package (``scripts/bench_quality.py fit`` writes it)."""
FIT_TABLE_FILE = MODEL_FILE.with_name("quality_fit_table.csv")
"""The rows it was fitted on (set/sweep, frame, the signals, the true IoU), shipped beside it."""
MODEL_FORMAT = "rslos3d.quality/1"


@dataclass(frozen=True)
class Feature:
    """One signal the predictor reads: its name, the sign its coefficient must have (+1 more is better, -1 more is
    worse, 0 free) and what it is."""

    name: str
    sign: int
    doc: str


FEATURES: tuple[Feature, ...] = (
    Feature("agreement", +1, "object IoU between pass 1 and pass 2 in this frame (0 where pass 1 labelled no object)"),
    Feature("sweep_agreement", +1, "median of ``agreement`` over the sweep's labelled object frames"),
    Feature("depth_agreement", +1, "share of the visible model's readings that lie on the model"),
    Feature("log_object_px", +1, "log(1 + object pixels), the pixels counted at 640 px wide"),
    Feature("no_depth_share", -1, "share of the object's pixels without a depth reading"),
    Feature("uncertain_share", -1, "pixels colour decided (the outline band, parts without readings) per object pixel"),
    Feature("in_front_share", -1, "share of the object's pixels where the model lies in front of the robot's meshes"),
    Feature("unexplained_share", -1, "foreground near the hand neither model explains, per labelled pixel"),
    Feature("visible_share", +1, "object pixels per pixel of the model's whole silhouette (the rest hidden)"),
    Feature("view_spread", +1, "how widely the sweep's views look at the object (``pass2.view_spread``)"),
    Feature("robot_silhouette_iou", +1, "the robot's rendered silhouette against the measurement (model check)"),
)
"""The signals, in the model's order."""
MAX_STANDARD_SCORE = 3.0
"""Each signal's standard score is clipped to +-this before its coefficient weighs it: a signal far outside what the
fit sets showed (a camera 2 m away where they held the hand 1 m away) says "far", not "20 times as far"."""
INTERVAL_FLOOR = 0.05
"""Added to sqrt(p (1 - p)) where the intervals are scaled: a prediction near 1 or 0 is not certain either."""


@dataclass(frozen=True)
class QualityConfig:
    """What report.md asks of a sweep's predicted IoU."""

    re_record_below: float = 0.75
    """Sweeps predicted below this object IoU are listed to record again (issue 35: a sweep scoring 0.90 or more must
    not be predicted below 0.75, one of 0.50 or less not above it: the line between the two)."""
    reason_min_logit: float = 0.25
    """A signal is named as a reason when it pulls the sweep's figure down by at least this much, in logits (about
    0.06 IoU near 0.7)."""
    max_reasons: int = 4
    """At most this many reasons per sweep."""
    mostly_no_depth_share: float = 0.5
    """A sweep whose median object frame has more than this share of its object pixels without a reading is "mostly
    without depth" (half: what "mostly" says), whatever the fit learned of it (pass 2 recovers much of such objects
    on the fit sets, so the predictor may not weigh it)."""
    in_front_share: float = 1 / 3
    """... more than this share (a third) where the model lies in front of the robot's meshes: "in front of the
    hand"."""
    min_view_spread: float = 0.1
    """... views spread less than this (``pass2.view_spread``: about what views within +-45 deg of one direction give,
    1 - sin(45 deg) / (pi / 4)): "too few views of one side"."""
    small_object_px: float = 100.0
    """... a median object smaller than this (px at 640 wide): "too small at that distance" (``evaluate``'s floor for
    an object all but hidden, ``metrics.MIN_OBJECT_PX``)."""


@dataclass(frozen=True)
class QualityModel:
    """The fitted predictor (see the module docstring): per feature its mean and scale on the fit data and its
    coefficient; the reference values of good sweeps (for the reasons); the intervals' normalised residual quantiles
    ``frame_interval`` / ``sweep_interval`` (low, high) at ``coverage``; where it came from (``provenance``)."""

    features: tuple[str, ...]
    mean: tuple[float, ...]
    scale: tuple[float, ...]
    coefficients: tuple[float, ...]
    intercept: float
    good_reference: tuple[float, ...]
    frame_interval: tuple[float, float]
    sweep_interval: tuple[float, float]
    coverage: float
    provenance: dict = field(default_factory=dict)

    def logits(self, X: np.ndarray) -> np.ndarray:
        """(N,) the linear predictor of feature rows ``X`` (N, F) in ``features`` order (NaN = unknown: the mean)."""
        Z = standard_scores(X, np.asarray(self.mean), np.asarray(self.scale))
        return self.intercept + Z @ np.asarray(self.coefficients)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(N,) predicted IoU in [0, 1] of feature rows ``X`` (N, F)."""
        return 1.0 / (1.0 + np.exp(-self.logits(X)))

    def interval(self, p: float | np.ndarray, sweep: bool = False) -> np.ndarray:
        """[low, high] (..., 2) around predictions ``p`` holding the truth ``coverage`` of the time on unseen sets."""
        low, high = self.sweep_interval if sweep else self.frame_interval
        p = np.asarray(p, np.float64)
        spread = np.sqrt(p * (1.0 - p)) + INTERVAL_FLOOR
        return np.clip(np.stack([p + low * spread, p + high * spread], -1), 0.0, 1.0)

    def to_dict(self) -> dict:
        return {"format": MODEL_FORMAT, "features": list(self.features), "mean": list(self.mean),
                "scale": list(self.scale), "coefficients": list(self.coefficients), "intercept": self.intercept,
                "good_reference": list(self.good_reference), "frame_interval": list(self.frame_interval),
                "sweep_interval": list(self.sweep_interval), "coverage": self.coverage,
                "provenance": self.provenance}


def standard_scores(X: np.ndarray, mean: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(N, F) the standard scores of feature rows ``X`` (N, F), clipped to +-``MAX_STANDARD_SCORE``; NaN (unknown)
    becomes 0 (the fit sets' mean)."""
    with np.errstate(invalid="ignore"):
        Z = (X - mean) / scale
    return np.clip(np.where(np.isfinite(Z), Z, 0.0), -MAX_STANDARD_SCORE, MAX_STANDARD_SCORE)


def read_model(path: str | Path = MODEL_FILE) -> QualityModel:
    """The predictor in ``path`` (``QualityModel.to_dict``'s JSON); ``InputError`` naming the field that is wrong."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise InputError(path, None, "the quality model's JSON (scripts/bench_quality.py fit)", str(error)) from None
    if not isinstance(data, dict) or data.get("format") != MODEL_FORMAT:
        raise InputError(path, "format", MODEL_FORMAT, data.get("format") if isinstance(data, dict) else data)
    names = tuple(f.name for f in FEATURES)
    if tuple(data.get("features") or ()) != names:
        raise InputError(path, "features", f"the features {list(names)} in this order", data.get("features"))
    for key in ("mean", "scale", "coefficients", "good_reference"):
        values = data.get(key)
        if not (isinstance(values, list) and len(values) == len(names)
                and all(isinstance(v, (int, float)) for v in values)):
            raise InputError(path, key, f"{len(names)} numbers", values)
    for key in ("frame_interval", "sweep_interval"):
        values = data.get(key)
        if not (isinstance(values, list) and len(values) == 2 and values[0] <= values[1]):
            raise InputError(path, key, "[low, high] normalised residual quantiles", values)
    return QualityModel(names, tuple(data["mean"]), tuple(data["scale"]), tuple(data["coefficients"]),
                        float(data["intercept"]), tuple(data["good_reference"]), tuple(data["frame_interval"]),
                        tuple(data["sweep_interval"]), float(data["coverage"]), dict(data.get("provenance") or {}))


def _share(part: float, whole: float) -> float:
    """``part / whole``, NaN (unknown) where ``whole`` is not positive."""
    return float(part) / float(whole) if whole > 0 else float("nan")


def _number(value: object) -> float:
    """A report field as a float, NaN (unknown) where it is missing or null."""
    return float(value) if isinstance(value, (int, float)) else float("nan")


def sweep_context(outcomes: Sequence[FrameOutcome], pass2: Mapping | None) -> dict[str, float]:
    """The sweep-wide signals of ``FEATURES`` from its frames' outcomes and its ``report.json`` pass-2 entry."""
    agreements = [o.pass2["pass1_iou"] for o in outcomes
                  if o.status == "labelled" and o.pass2 and o.pass2.get("pass1_iou") is not None]
    return {"sweep_agreement": float(np.median(agreements)) if agreements else 0.0,
            "view_spread": _number((pass2 or {}).get("view_spread"))}


def frame_features(outcome: FrameOutcome, context: Mapping[str, float], width_px: int) -> np.ndarray:
    """(F,) the signals of ``FEATURES`` of one labelled frame with object pixels (NaN where unknown), its sweep's
    ``context`` (``sweep_context``), its image ``width_px`` wide."""
    pass2 = outcome.pass2 or {}
    object_px = float(outcome.object_px)
    agreement = pass2.get("pass1_iou")
    values = {
        "agreement": 0.0 if agreement is None else float(agreement),
        "depth_agreement": _number(pass2.get("depth_agreement")),
        "log_object_px": float(np.log1p(object_px * (REFERENCE_WIDTH_PX / width_px) ** 2)),
        "no_depth_share": _share(_number(pass2.get("no_depth_px")), object_px),
        "uncertain_share": min(_share(_number(pass2.get("uncertain_px")), object_px), 3.0),
        "in_front_share": _share(_number(pass2.get("in_front_px")), object_px),
        "unexplained_share": _share(_number(pass2.get("unexplained_px")),
                                    object_px + _number(pass2.get("unexplained_px"))),
        "visible_share": min(_share(object_px, _number(pass2.get("amodal_px"))), 1.5),
        "robot_silhouette_iou": _number((outcome.model or {}).get("silhouette_iou")),
        **context,
    }
    return np.array([values[f.name] for f in FEATURES], np.float64)


def expected_scored(outcome: FrameOutcome) -> bool:
    """Whether DESIGN.md is expected to score the frame: skipped (scored 0, as DESIGN.md counts it), or labelled with
    object pixels. A labelled frame without any most likely shows no object in gt either (the arm hides it): on the
    fit sets 24 of 30 such frames were not scored, even where the model's amodal silhouette fell in the image."""
    if outcome.status != "labelled":
        return True
    return outcome.object_px > 0


@dataclass(frozen=True)
class FrameQuality:
    """A frame's predicted object IoU and its interval [low, high]; ``scored`` False where no object is expected."""

    predicted_iou: float
    interval: tuple[float, float]
    scored: bool


@dataclass(frozen=True)
class SweepQuality:
    """A sweep's predicted object IoU (DESIGN.md's score: the mean over its scored frames, skipped ones 0), its
    interval, every frame's figure by id and, where it is below ``QualityConfig.re_record_below``, why."""

    predicted_iou: float | None
    interval: tuple[float, float] | None
    frames: Mapping[str, FrameQuality]
    reasons: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {"predicted_iou": None if self.predicted_iou is None else round(self.predicted_iou, 4),
                "predicted_iou_interval": None if self.interval is None else [round(v, 4) for v in self.interval],
                "re_record": list(self.reasons)}


def predict_sweep(outcomes: Sequence[FrameOutcome], pass2: Mapping | None, width_px: int,
                  model: QualityModel, config: QualityConfig = QualityConfig()) -> SweepQuality:
    """The predicted IoU of an object sweep's frames and of the sweep (see the module docstring)."""
    context = sweep_context(outcomes, pass2)
    frames: dict[str, FrameQuality] = {}
    rows, ids = [], []
    for outcome in outcomes:
        if outcome.status == "labelled" and outcome.object_px > 0:
            rows.append(frame_features(outcome, context, width_px))
            ids.append(outcome.id)
        else:
            frames[outcome.id] = FrameQuality(0.0, (0.0, 0.0), expected_scored(outcome))
    X = np.stack(rows) if rows else None
    if X is not None:
        p = model.predict(X)
        for frame_id, value, (low, high) in zip(ids, p, model.interval(p)):
            frames[frame_id] = FrameQuality(float(value), (float(low), float(high)), True)
    ordered = {o.id: frames[o.id] for o in outcomes}
    scored = [f.predicted_iou for f in ordered.values() if f.scored]
    if not scored:
        return SweepQuality(None, None, ordered)
    mean = float(np.mean(scored))
    low, high = model.interval(mean, sweep=True)
    reasons = re_record_reasons(outcomes, X, model, config) if mean < config.re_record_below else ()
    return SweepQuality(mean, (float(low), float(high)), ordered, reasons)


def re_record_reasons(outcomes: Sequence[FrameOutcome], X: np.ndarray | None, model: QualityModel,
                      config: QualityConfig = QualityConfig()) -> tuple[str, ...]:
    """Why a sweep's figure is low, in words a person records by: its skipped frames first; then what
    the recording did (``QualityConfig``'s limits on the median frame: mostly without depth, in front of the hand,
    too few directions, too small); then the other signals pulling the median frame furthest below the development
    sets' good sweeps (``QualityModel.good_reference``, by at least ``reason_min_logit``)."""
    reasons = []
    skipped = sum(o.status != "labelled" for o in outcomes)
    if skipped:
        reasons.append(f"{skipped} of {len(outcomes)} frames skipped (report.md says why)")
    if X is None:
        return tuple(reasons)
    median = _column_medians(X)
    value = dict(zip((f.name for f in FEATURES), median))
    named = set()
    for name, broken in (("no_depth_share", value["no_depth_share"] > config.mostly_no_depth_share),
                         ("in_front_share", value["in_front_share"] > config.in_front_share),
                         ("view_spread", value["view_spread"] < config.min_view_spread),
                         ("log_object_px", np.expm1(value["log_object_px"]) < config.small_object_px)):
        if broken:
            reasons.append(_reason(name, float(value[name])))
            named.add(name)
    coefficients, scale = np.asarray(model.coefficients), np.asarray(model.scale)
    pull = coefficients * (median - np.asarray(model.good_reference)) / scale
    for index in np.argsort(pull):
        name = FEATURES[index].name
        if len(reasons) >= config.max_reasons or not np.isfinite(pull[index]) or pull[index] > -config.reason_min_logit:
            break
        if name not in named and not (name == "agreement" and "sweep_agreement" in named):
            reasons.append(_reason(name, float(median[index])))
            named.add(name)
    return tuple(reasons[:config.max_reasons])


def _reason(name: str, value: float) -> str:
    """A signal's value said as what to change in the recording."""
    texts = {
        "agreement": f"frames disagree with the sweep's model (pass 1 / pass 2 IoU {value:.2f}): look at the overlays",
        "sweep_agreement": f"frames disagree with the sweep's model (median pass 1 / pass 2 IoU {value:.2f}): "
                           "look at the overlays",
        "depth_agreement": f"readings off the model ({value:.0%} on it): a bumped camera, a slipping grasp or a "
                           "wrong joint reading",
        "log_object_px": f"too small at that distance ({np.expm1(value):.0f} px at 640 wide): hold it nearer the "
                         "camera",
        "no_depth_share": f"object mostly without depth ({value:.0%} of its pixels read nothing): dark, shiny or "
                          "thin; nearer the camera or a matte cover",
        "uncertain_share": f"outline decided by colour alone ({value:.0%} of its pixels): a background of another "
                           "colour, or nearer the camera",
        "in_front_share": f"in front of the hand ({value:.0%} of its pixels): turn the wrist so the hand is beside or "
                          "behind it",
        "unexplained_share": f"foreground near the hand neither model explains ({value:.0%}): a cable, a second "
                             "object, or the grasp moved",
        "visible_share": f"mostly hidden ({value:.0%} of the model's silhouette seen): the fingers cover it",
        "view_spread": f"too few views of one side (view spread {value:.2f}): turn the wrist through more directions",
        "robot_silhouette_iou": f"robot model off the measurement (silhouette IoU {value:.2f}): check the "
                                "calibration (calib check)",
    }
    return texts[name]


def fit_model(X: np.ndarray, y: np.ndarray, sweep_of: Sequence[str], set_of: Sequence[str],
              ridge: float = 1.0, coverage: float = 0.8, provenance: Mapping | None = None,
              sweep_checked: tuple[np.ndarray, np.ndarray] | None = None) -> QualityModel:
    """Fits ``QualityModel`` on frame rows ``X`` (N, F) with true IoU ``y`` (N,), each row's sweep and set names.

    Soft-target logistic regression by Newton's method on the clipped standard scores (``standard_scores``), rows
    weighted so every sweep weighs the same, an L2 ``ridge`` on the coefficients; a coefficient whose sign
    contradicts its ``Feature.sign`` is held at 0 and the rest fitted again (so the prediction is monotone in every
    signal the way it must be). The intervals:
    residuals of a leave-one-set-out fit, normalised by sqrt(p (1 - p)) + ``INTERVAL_FLOOR``, their quantiles at
    (1 -/+ ``coverage``) / 2, for frames and for the sweeps' figures: ``sweep_checked`` (true, predicted) per sweep,
    each predicted by a fit that had not seen its set (``predict_sweep``, as collect predicts it), else the means of
    the frame rows' out-of-set predictions."""
    X, y = np.asarray(X, np.float64), np.clip(np.asarray(y, np.float64), 0.0, 1.0)
    sweeps, sets = np.asarray(sweep_of), np.asarray(set_of)
    mean = np.nanmean(X, axis=0)
    scale = np.nanstd(X, axis=0)
    scale = np.where(scale > 1e-9, scale, 1.0)
    Z = standard_scores(X, mean, scale)
    _, counts = np.unique(sweeps, return_inverse=True)
    per_sweep = np.bincount(counts)
    weights = 1.0 / per_sweep[counts]
    weights *= len(y) / weights.sum()
    signs = np.array([f.sign for f in FEATURES])
    intercept, coefficients = _fit_signed(Z, y, weights, signs, ridge)
    # Out-of-set residuals for the intervals.
    predicted = np.zeros(len(y))
    for name in np.unique(sets):
        held = sets == name
        b0, b = _fit_signed(Z[~held], y[~held], weights[~held], signs, ridge)
        predicted[held] = 1.0 / (1.0 + np.exp(-(b0 + Z[held] @ b)))
    tail = (1.0 - coverage) / 2.0
    frame_q = _normalised_quantiles(y, predicted, tail)
    names = np.unique(sweeps)
    sweep_true = np.array([y[sweeps == s].mean() for s in names])
    sweep_pred = np.array([predicted[sweeps == s].mean() for s in names])
    if sweep_checked is not None:
        sweep_true, sweep_pred = (np.asarray(a, np.float64) for a in sweep_checked)
    sweep_q = _normalised_quantiles(sweep_true, sweep_pred, tail)
    good = np.array([y[sweeps == s].mean() >= 0.85 for s in names])
    good_rows = np.isin(sweeps, names[good]) if good.any() else np.ones(len(y), bool)
    reference = _column_medians(X[good_rows])
    return QualityModel(tuple(f.name for f in FEATURES), tuple(float(v) for v in mean), tuple(float(v) for v in scale),
                        tuple(float(v) for v in coefficients), float(intercept),
                        tuple(float(v) for v in np.nan_to_num(reference, nan=0.0)), frame_q, sweep_q, coverage,
                        dict(provenance or {}))


def _column_medians(X: np.ndarray) -> np.ndarray:
    """(F,) each column's median over its known (finite) values, NaN for a column with none."""
    return np.array([np.median(column[np.isfinite(column)]) if np.isfinite(column).any() else np.nan
                     for column in np.asarray(X, np.float64).T])


def _normalised_quantiles(truth: np.ndarray, predicted: np.ndarray, tail: float) -> tuple[float, float]:
    spread = np.sqrt(predicted * (1.0 - predicted)) + INTERVAL_FLOOR
    residual = (truth - predicted) / spread
    return float(np.quantile(residual, tail)), float(np.quantile(residual, 1.0 - tail))


def _fit_signed(Z: np.ndarray, y: np.ndarray, w: np.ndarray, signs: np.ndarray,
                ridge: float) -> tuple[float, np.ndarray]:
    """(intercept, coefficients) of the soft-target logistic regression with every coefficient's sign held."""
    free = np.ones(Z.shape[1], bool)
    while True:
        b0, b = _fit_logistic(Z[:, free], y, w, ridge)
        coefficients = np.zeros(Z.shape[1])
        coefficients[free] = b
        wrong = free & (signs != 0) & (np.sign(coefficients) == -signs) & (coefficients != 0)
        if not wrong.any():
            return b0, coefficients
        # Hold the worst offender at 0 and fit the rest again.
        worst = np.argmax(np.where(wrong, np.abs(coefficients), -1.0))
        free[worst] = False


def _fit_logistic(Z: np.ndarray, y: np.ndarray, w: np.ndarray, ridge: float,
                  iterations: int = 50) -> tuple[float, np.ndarray]:
    """Newton's method on sum w (y log p + (1 - y) log(1 - p)) - ridge |b|^2 / 2 (no ridge on the intercept)."""
    A = np.column_stack([np.ones(len(y)), Z])
    beta = np.zeros(A.shape[1])
    beta[0] = np.log(np.clip(np.average(y, weights=w), 1e-3, 1 - 1e-3)
                     / (1 - np.clip(np.average(y, weights=w), 1e-3, 1 - 1e-3)))
    penalty = np.full(A.shape[1], ridge)
    penalty[0] = 0.0
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-(A @ beta)))
        gradient = A.T @ (w * (y - p)) - penalty * beta
        hessian = (A * (w * p * (1 - p))[:, None]).T @ A + np.diag(penalty)
        step = np.linalg.solve(hessian, gradient)
        beta += step
        if np.abs(step).max() < 1e-8:
            break
    return float(beta[0]), beta[1:]


RETENTION_STEPS = tuple(round(0.05 * i, 2) for i in range(20))
"""The thresholds ``retention_curve`` tries: 0, 0.05, ..., 0.95."""


def retention_curve(predicted: Sequence[float], true: Sequence[float | None] | None = None,
                    thresholds: Sequence[float] = RETENTION_STEPS) -> list[dict]:
    """What ``--min-predicted-iou X`` keeps, for each X of ``thresholds``: the share and number of frames kept and
    their mean predicted IoU, and (where ``true`` gives a frame's IoU against gt; None where it has none) their mean
    true IoU. ``predicted`` (N,) per labelled object frame."""
    p = np.asarray(predicted, np.float64)
    t = np.full(len(p), np.nan) if true is None else np.array([np.nan if v is None else v for v in true], np.float64)
    rows = []
    for x in thresholds:
        kept = p >= x
        known = kept & np.isfinite(t)
        rows.append({"min_predicted_iou": float(x), "frames_kept": int(kept.sum()),
                     "kept_share": float(kept.mean()) if len(p) else 0.0,
                     "mean_predicted_iou": float(p[kept].mean()) if kept.any() else None,
                     "mean_true_iou": float(t[known].mean()) if known.any() else None})
    return rows
