"""COCO scores with pycocotools: ``COCOeval`` of detections or of a labels export against the same output's
ground-truth export (``score_against_gt``: what ``export_coco --score-gt`` and the downstream experiment report).
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, cast

from .coco import CocoConfig, CocoSummary, coco_document, export_coco
from .imageio import read_json, write_json_atomic
from .sweep import Sweep

if TYPE_CHECKING:  # pycocotools is imported only by the functions that need it
    from pycocotools.coco import COCO

COCO_STATS = ("AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm", "ARl")
"""The 12 numbers of ``COCOeval.summarize`` in order (-1 where a size range has no instance)."""


def load_coco(path_or_data: str | Path | dict) -> COCO:
    """A pycocotools ``COCO`` of a JSON file or dict, its progress prints silenced."""
    from pycocotools.coco import COCO

    with contextlib.redirect_stdout(io.StringIO()):
        if isinstance(path_or_data, dict):
            coco = COCO()
            coco.dataset = path_or_data
            coco.createIndex()
        else:
            coco = COCO(str(path_or_data))
    return coco


def coco_eval(ground_truth: COCO | str | Path | dict, results: Sequence[dict], iou_type: str,
              category_ids: Sequence[int] | None = None, image_ids: Sequence[int] | None = None) -> dict[str, float]:
    """COCOeval of ``results`` (COCO result dicts) against ``ground_truth`` (a ``COCO``, a path or a dict).

    ``iou_type`` is ``segm`` or ``bbox``. Returns ``COCO_STATS`` -> value; with no results every
    AP/AR is 0 (pycocotools cannot load an empty result list).
    """
    from pycocotools.cocoeval import COCOeval

    gt: COCO = ground_truth if hasattr(ground_truth, "getAnnIds") else load_coco(ground_truth)
    if not results:
        return {name: 0.0 for name in COCO_STATS}
    with contextlib.redirect_stdout(io.StringIO()):
        detections = gt.loadRes([dict(r) for r in results])
        evaluator = COCOeval(gt, detections, iou_type)
        if category_ids is not None:
            evaluator.params.catIds = list(category_ids)
        if image_ids is not None:
            evaluator.params.imgIds = list(image_ids)
        evaluator.evaluate()
        evaluator.accumulate()
        evaluator.summarize()
    return {name: float(v) for name, v in zip(COCO_STATS, evaluator.stats)}


def annotations_as_results(document: dict) -> list[dict]:
    """The annotations of a COCO document as detections of score 1 (the self-check: AP 1.0 against itself)."""
    return [{"image_id": a["image_id"], "category_id": a["category_id"], "segmentation": a["segmentation"],
             "bbox": a["bbox"], "score": 1.0} for a in document["annotations"] if not a.get("iscrowd", 0)]


def merged_document(paths: Sequence[str | Path]) -> dict:
    """One COCO document of several written by one export (train.json + val.json: ids are unique across them)."""
    # read_json gives an object (its readers check it): these are export_coco's own files, JSON objects
    documents = [cast(dict, read_json(p)) for p in paths]
    return coco_document([i for d in documents for i in d["images"]], [a for d in documents for a in d["annotations"]],
                         documents[0]["categories"], "merged")


def score_against_gt(labels: CocoSummary, out: str | Path, config: CocoConfig,
                     sweeps: Sequence[Sweep | str | Path] | None = None) -> dict[str, dict[str, float]]:
    """``score_labels`` of the export ``labels`` (of collect output ``out``) against the same frames' gt/, exported
    beside it as exact RLE whatever the labels' format (filled holes then count as errors); the scores are added to
    the labels' ``export.json`` as ``against_gt``."""
    gt = export_coco(out, replace(config, source="gt", folder=None, mask_format="rle"), sweeps)
    scores = score_labels(labels, gt)
    report = cast(dict, read_json(labels.export_json))  # export_coco's own export.json, an object
    report["against_gt"] = {"gt_export": str(gt.folder), **scores}
    write_json_atomic(labels.export_json, report)
    return scores


def score_labels(labels: CocoSummary, gt: CocoSummary) -> dict[str, dict[str, float]]:
    """COCO AP (``bbox``, ``segm``) of a labels export, as detections of score 1, against the gt export of
    the same output folder (train and val together).

    Scored: the frames collect labelled, i.e. those the labels export holds and those whose only
    instance it dropped (misses here); frames collect skipped (or could not be read) are not.
    """
    predicted = merged_document([labels.train_json, labels.val_json])
    truth = merged_document([gt.train_json, gt.val_json])
    dropped = {(d["sweep"], d["id"]) for d in cast(dict, read_json(labels.export_json))["not_exported"]
               if d["reason"] == "no instance kept"}
    held = {(i["sweep"], i["frame_id"]) for i in predicted["images"]} | dropped
    image_ids = [i["id"] for i in truth["images"] if (i["sweep"], i["frame_id"]) in held]
    results = annotations_as_results(predicted)
    return {iou_type: coco_eval(truth, results, iou_type, image_ids=image_ids) for iou_type in ("bbox", "segm")}
