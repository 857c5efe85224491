"""Scale-out: 1 worker, N local workers and Ray actors write identical outputs; engines stream in order."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rslos3d.collect import main as collect_main
from rslos3d.engines import EngineConfig, LocalProcesses, _ordered, make_engine
from rslos3d.synth.__main__ import main as synth_main
from rslos3d.testing import comparable_outputs
from rslos3d.train_srn import main as train_srn_main

FAST_SRN = ["--epochs", "8", "--samples-per-epoch", "32", "--input-width", "160"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("scale_data")
    assert synth_main(["--out", str(out), "--frames", "5", "--size", "320x240", "--objects", "mug",
                       "--arm-sweeps", "1", "--background-frames", "1"]) == 0
    return out


@pytest.fixture(scope="module")
def srn(dataset, tmp_path_factory):
    path = tmp_path_factory.mktemp("scale_srn") / "srn.pt"
    assert train_srn_main([str(dataset), "--out", str(path), *FAST_SRN]) == 0
    return path


def _statuses(out: Path) -> list:
    report = json.loads((out / "report.json").read_text())
    return [(name, f["id"], f["status"], f["reason"], f["foreground_px"], f["object_px"])
            for name, sweep in sorted(report["sweeps"].items()) for f in sweep["outcomes"]]


def test_one_worker_two_workers_and_ray_write_identical_outputs(dataset, srn, tmp_path):
    runs = {"1": ["--workers", "1"], "2": ["--workers", "2"], "ray": ["--workers", "2", "--engine", "ray"]}
    for name, flags in runs.items():  # the arm subtracted by the model: every object frame labelled, clouds fused
        assert collect_main([str(dataset), "--out", str(tmp_path / name), "--arm-mask", "model", *flags]) == 0
    reference = comparable_outputs(tmp_path / "1")
    assert sum(k.startswith("labels/object_mug/") for k in reference) == 5 and "clouds/mug.ply" in reference
    assert "coco/train.json" in reference
    for name in ("2", "ray"):
        outputs = comparable_outputs(tmp_path / name)
        assert outputs.keys() == reference.keys(), name
        assert [k for k in reference if outputs[k] != reference[k]] == [], name
        assert _statuses(tmp_path / name) == _statuses(tmp_path / "1")
    # The SRN held by each Ray actor: the same masks as in this process (the per-frame object pixel counts and the
    # labels are compared; the SRN's masks are not the URDF's, so the SRN was used).
    for name, flags in {"srn_1": [], "srn_ray": ["--workers", "2", "--engine", "ray"]}.items():
        assert collect_main([str(dataset), "--out", str(tmp_path / name), "--srn", str(srn), *flags]) == 0
    assert _statuses(tmp_path / "srn_ray") == _statuses(tmp_path / "srn_1")
    srn_objects = [status[5] for status in _statuses(tmp_path / "srn_1") if status[0].startswith("object_")]
    assert srn_objects != [status[5] for status in _statuses(tmp_path / "1") if status[0].startswith("object_")]
    assert comparable_outputs(tmp_path / "srn_ray") == comparable_outputs(tmp_path / "srn_1")


def test_a_run_resumed_with_another_worker_count_keeps_the_finished_frames(dataset, srn, tmp_path):
    out = tmp_path / "out"
    assert collect_main([str(dataset / "sweeps" / "arm_00"), "--out", str(out)]) == 0
    before = comparable_outputs(out)
    assert collect_main([str(dataset / "sweeps" / "arm_00"), "--out", str(out), "--workers", "2"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["resumed_frames"] == 5 and comparable_outputs(out) == before


def _square(job, item):
    return job * item * item


def test_engines_yield_in_input_order_with_a_bounded_window():
    pulled, consumed = [], []

    def items():
        for i in range(50):
            pulled.append(i)
            yield i

    results = _ordered(lambda i: i, lambda handle: handle, items(), in_flight=4)
    for value in results:
        consumed.append(value)
        assert len(pulled) - len(consumed) <= 4  # never more than the window ahead: a long sweep streams
    assert consumed == list(range(50))
    with LocalProcesses(2, 1) as engine:
        assert list(engine.map(_square, 3, range(20))) == [3 * i * i for i in range(20)]
    with make_engine(EngineConfig()) as engine:
        assert list(engine.map(_square, 2, iter([1, 2, 3]))) == [2, 8, 18]


def test_bad_engine_settings_are_refused(dataset, tmp_path, capsys):
    assert collect_main([str(dataset), "--out", str(tmp_path / "o"), "--workers", "0"]) == 2
    assert "EngineConfig: field 'workers': expected an integer >= 1, got 0" in capsys.readouterr().err
    with pytest.raises(ValueError, match="field 'engine': expected one of"):
        EngineConfig(engine="dask")


def _job_size(job, item):
    """A unit of work for the test below: what the worker got, and whether it unpickled the job before."""
    import os

    from rslos3d import engines

    return len(job), item, os.getpid(), len(engines._SHIPPED)


def test_a_large_job_is_shipped_once_as_a_file_and_removed():
    """A job over ``SHIP_INLINE_BYTES`` (pass 2's model and free space) goes to local workers as one temporary file,
    not with every item; the results come in order and the file is gone once the map ends."""
    from rslos3d import engines

    big = b"x" * (engines.SHIP_INLINE_BYTES + 1)
    shipped = engines.ShippedJob.of(big)
    assert shipped.data is None and shipped.path is not None and Path(shipped.path).exists()
    assert engines._shipped_job(shipped) == big and engines._shipped_job(shipped) is engines._shipped_job(shipped)
    shipped.remove()
    assert not Path(shipped.path).exists()
    assert engines.ShippedJob.of(b"small").path is None
    folder = Path("/dev/shm") if Path("/dev/shm").is_dir() else None
    before = set(folder.glob("rslos3d-job-*")) if folder else set()
    with engines.LocalProcesses(2, 1) as engine:
        results = list(engine.map(_job_size, big, range(6)))
    assert [r[1] for r in results] == list(range(6)) and all(r[0] == len(big) for r in results)
    assert all(r[3] >= 1 for r in results)  # each worker kept the job it unpickled
    if folder:
        assert set(folder.glob("rslos3d-job-*")) == before
