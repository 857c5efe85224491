"""report.json: the typed report written and read back, and the reader's errors naming file and field."""

from __future__ import annotations

import json
import math

import pytest

from rslos3d.errors import InputError
from rslos3d.report import (
    REPORT_FORMAT,
    CollectReport,
    FrameOutcome,
    SrnRecord,
    SweepReport,
    read_report,
    write_report,
)


def _report() -> CollectReport:
    outcomes = (FrameOutcome("object_mug", "000000", "labelled", None, ("hand_palm_link",), 900, 120,
                             {"read": 1.5}, model={"silhouette_iou": 0.9}),
                FrameOutcome("object_mug", "000001", "skipped", "robot out of view"))
    arm = (FrameOutcome("arm_00", "000000", "labelled", None, ("link_a",), 800),)
    srn = SrnRecord("srn/srn.pt", False, 0.96, 11, epochs_run=12, minutes=1.4, train_frames=60, val_frames=12,
                    history=({"epoch": 1, "loss": 0.5, "val_iou": 0.8},))
    return CollectReport({"arm_00": SweepReport("arm_00", "/data/arm_00", "arm", None, 1, arm),
                          "object_mug": SweepReport("object_mug", "/data/object_mug", "object", "mug", 2, outcomes)},
                         {"read": 1.5}, 0, srn, metrics={"object_miou": 0.9}, notes=("a note",), config={"passes": 2})


def test_a_written_report_reads_back_the_same(tmp_path):
    report = _report()
    path = write_report(tmp_path, report)
    assert json.loads(path.read_text())["format"] == REPORT_FORMAT
    again = read_report(tmp_path)
    assert again.to_dict() == report.to_dict()
    assert again.sweeps["object_mug"].outcome("000001").reason == "robot out of view"
    assert (again.sweeps["object_mug"].labelled, again.sweeps["object_mug"].skipped) == (1, 1)
    assert again.labelled_frames() == [("object_mug", "000000"), ("arm_00", "000000")]  # object sweeps first
    assert again.srn == report.srn and again.srn.history[0]["val_iou"] == 0.8


def test_a_given_srn_and_an_older_report_without_roots_read(tmp_path):
    given = SrnRecord("ckpt.pt", True, 0.97, 12, "fcn")
    assert given.to_dict() == {"checkpoint": "ckpt.pt", "given": True, "val_iou": 0.97, "epoch": 12, "kind": "fcn"}
    data = _report().to_dict()
    del data["sweeps"]["arm_00"]["root"]  # an older collect wrote no root
    data["srn"] = dict(given.to_dict(), minutes=float("nan"), newer_field=1)  # fields of a later version ignored
    (tmp_path / "report.json").write_text(json.dumps(data))
    report = read_report(tmp_path / "report.json")
    assert report.sweeps["arm_00"].root is None and report.srn.kind == "fcn" and math.isnan(report.srn.minutes)


@pytest.mark.parametrize("edit, field", [
    (lambda d: d.update(format="rslos3d.sweep/1"), "format"),
    (lambda d: d.update(sweeps=[]), "sweeps"),
    (lambda d: d["sweeps"]["arm_00"].update(outcomes={}), "sweeps.arm_00.outcomes"),
    (lambda d: d["sweeps"]["arm_00"]["outcomes"][0].update(status="done"), "sweeps.arm_00.outcomes[0].status"),
    (lambda d: d["sweeps"]["arm_00"]["outcomes"][0].update(id=7), "sweeps.arm_00.outcomes[0].id"),
    (lambda d: d["sweeps"]["arm_00"].update(root=3), "sweeps.arm_00.root"),
    (lambda d: d.update(metrics=[1]), "metrics"),
    (lambda d: d.update(srn="srn.pt"), "srn"),
], ids=["format", "sweeps", "outcomes", "status", "id", "root", "metrics", "srn"])
def test_a_malformed_report_is_an_input_error_naming_the_field(tmp_path, edit, field):
    data = _report().to_dict()
    edit(data)
    (tmp_path / "report.json").write_text(json.dumps(data))
    with pytest.raises(InputError) as error:
        read_report(tmp_path)
    assert error.value.field == field and str(tmp_path / "report.json") in str(error.value)


def test_a_missing_report_says_how_to_make_one(tmp_path):
    with pytest.raises(InputError, match=r"report\.json: expected a collect report \(python -m rslos3d.collect"):
        read_report(tmp_path)
