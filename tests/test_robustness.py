"""Robustness of collect: a bad frame is skipped with its reason while the others come out as in a clean run; a
killed run resumes to the same outputs. (The readers' bounded fuzz: tests/test_fuzz.py.)

Each collect run here labels a 160x120 synthetic sweep and trains no SRN, so the file runs in about half a
minute on two cores.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rslos3d.collect import main as collect_main
from rslos3d.imageio import TEMP_NAME_PATTERN, read_label, remove_temporaries, temporaries, write_bytes_atomic
from rslos3d.testing import assert_same_outputs, without_run_dependent

FAULTY = "000001"
"""The frame each fault case breaks; frames 000000, 000002 and 000003 must come out as in the clean run."""

# ----------------------------------------------------------------------------------------------- helpers
@pytest.fixture(scope="module")
def dataset(tiny_dataset) -> Path:
    """A synthetic dataset: arm_00 (4 frames), background_00 (1 frame), object_mug (4 frames), 160x120."""
    return tiny_dataset(4)


def _copy_arm_sweep(dataset: Path, tmp_path: Path) -> Path:
    """A copy of the dataset (its sweep.json files point to ../../calib and ../../robots); returns its arm sweep."""
    shutil.copytree(dataset, tmp_path / "data")
    return (tmp_path / "data" / "sweeps" / "arm_00").resolve()


def _edit_sweep_json(sweep: Path, edit) -> None:
    data = json.loads((sweep / "sweep.json").read_text())
    edit(data)
    (sweep / "sweep.json").write_text(json.dumps(data))  # NaN / Infinity written as Python's JSON does


def _outcomes(out: Path) -> dict[tuple[str, str], dict]:
    """report.json's per-frame outcomes by (sweep, frame id), timings left out."""
    report = json.loads((out / "report.json").read_text())
    return {(o["sweep"], o["id"]): without_run_dependent(o) for entry in report["sweeps"].values()
            for o in entry["outcomes"]}


def _files(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` by its path relative to it, with its bytes."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _collect(inputs, out: Path, *options: str) -> tuple[int, dict, dict]:
    """Runs the collect CLI: (exit code, outcomes as ``_outcomes``, label files as ``_files``)."""
    rc = collect_main([*map(str, inputs), "--out", str(out), *options])
    if not (out / "report.json").exists():
        return rc, {}, {}
    return rc, _outcomes(out), _files(out / "labels")


@pytest.fixture(scope="module")
def clean_run(dataset, tmp_path_factory) -> tuple[dict, dict]:
    """Outcomes and label bytes of the untouched arm sweep: what every fault case is compared with."""
    rc, outcomes, labels = _collect([dataset / "sweeps" / "arm_00"], tmp_path_factory.mktemp("clean") / "out")
    assert rc == 0
    assert [o["status"] for o in outcomes.values()] == ["labelled"] * 4 and len(labels) == 4
    return outcomes, labels


# ------------------------------------------------------------------- 1. faults in a sweep given to collect
def _corrupt(path: Path) -> None:
    """Overwrites ``path`` with as many random bytes (a fixed seed)."""
    path.write_bytes(np.random.default_rng(0).bytes(path.stat().st_size))


def _truncate(path: Path) -> None:
    """Keeps the first half of ``path`` (a copy cut short)."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


UNDECODABLE = "expected a readable PNG image, got a file OpenCV cannot decode (corrupt or truncated?)"


def _fault_rgb_corrupted(sweep: Path) -> str:
    _corrupt(sweep / "rgb" / f"{FAULTY}.png")
    return f"unreadable input: {sweep / 'rgb' / f'{FAULTY}.png'}: {UNDECODABLE}"


def _fault_rgb_truncated(sweep: Path) -> str:
    _truncate(sweep / "rgb" / f"{FAULTY}.png")
    return f"unreadable input: {sweep / 'rgb' / f'{FAULTY}.png'}: {UNDECODABLE}"


def _fault_depth_corrupted(sweep: Path) -> str:
    _corrupt(sweep / "depth" / f"{FAULTY}.png")
    return f"unreadable input: {sweep / 'depth' / f'{FAULTY}.png'}: {UNDECODABLE}"


def _fault_depth_truncated(sweep: Path) -> str:
    _truncate(sweep / "depth" / f"{FAULTY}.png")
    return f"unreadable input: {sweep / 'depth' / f'{FAULTY}.png'}: {UNDECODABLE}"


def _fault_depth_missing(sweep: Path) -> str:
    (sweep / "depth" / f"{FAULTY}.png").unlink()
    return f"unreadable input: {sweep / 'depth' / f'{FAULTY}.png'}: expected an existing image file, got no such file"


def _fault_joint_nan(sweep: Path) -> str:
    _edit_sweep_json(sweep, lambda d: d["frames"][1]["joints"].update(wrist_roll_joint=float("nan")))
    return "non-finite joint reading: wrist_roll_joint"


def _fault_joints_infinite(sweep: Path) -> str:
    _edit_sweep_json(sweep, lambda d: d["frames"][1]["joints"].update(arm_flex_joint=float("inf"),
                                                                      arm_lift_joint=float("-inf")))
    return "non-finite joint reading: arm_flex_joint, arm_lift_joint"


@pytest.mark.parametrize("fault", [_fault_rgb_corrupted, _fault_rgb_truncated, _fault_depth_corrupted,
                                   _fault_depth_truncated, _fault_depth_missing, _fault_joint_nan,
                                   _fault_joints_infinite], ids=lambda f: f.__name__[len("_fault_"):])
def test_a_bad_frame_is_skipped_and_the_others_come_out_as_in_a_clean_run(dataset, clean_run, tmp_path, fault):
    sweep = _copy_arm_sweep(dataset, tmp_path)
    reason = fault(sweep)
    rc, outcomes, labels = _collect([sweep], tmp_path / "out")
    assert rc == 0
    clean_outcomes, clean_labels = clean_run
    bad = outcomes.pop(("arm_00", FAULTY))
    assert (bad["status"], bad["reason"]) == ("skipped", reason)
    assert outcomes == {k: v for k, v in clean_outcomes.items() if k != ("arm_00", FAULTY)}
    assert labels == {k: v for k, v in clean_labels.items() if k != f"arm_00/{FAULTY}.png"}  # the same bytes
    assert f"| arm_00 | {FAULTY} | {reason} |" in (tmp_path / "out" / "report.md").read_text()
    assert temporaries(tmp_path / "out") == []


def test_a_broken_ground_truth_file_costs_the_metrics_not_the_label(dataset, clean_run, tmp_path):
    sweep = _copy_arm_sweep(dataset, tmp_path)
    _corrupt(sweep / "gt" / f"{FAULTY}.png")
    rc, outcomes, labels = _collect([sweep], tmp_path / "out")
    assert rc == 0
    assert (outcomes, labels) == clean_run
    metrics = json.loads((tmp_path / "out" / "report.json").read_text())["metrics"]
    assert metrics == {"error": f"{sweep / 'gt' / f'{FAULTY}.png'}: {UNDECODABLE}"}


@pytest.mark.parametrize("edit, field, message", [
    (lambda d: d["frames"][2].update(id=FAULTY), "frames[2].id",
     f"expected ids unique within the sweep, got '{FAULTY}' again (first at frames[1])"),
    (lambda d: d["frames"][1]["joints"].update(wrist_roll_joint="1.2"), "frames[1].joints.wrist_roll_joint",
     "expected a number (radians or metres), got \"1.2\""),
    (lambda d: d["frames"][1]["joints"].update(wrist_roll_joint=None), "frames[1].joints.wrist_roll_joint",
     "expected a number (radians or metres), got null"),
    (lambda d: d["frames"][1]["joints"].update(wrist_roll_joint=10 ** 400), "frames[1].joints.wrist_roll_joint",
     "expected a number (radians or metres) within float range (|x| < 1.8e308), got an integer of 401 digits"),
], ids=["duplicate id", "joint a string", "joint null", "joint beyond float range"])
def test_a_malformed_sweep_json_stops_collect_before_any_work(dataset, tmp_path, capsys, edit, field, message):
    """A type error in sweep.json is the file's problem, not a frame's: exit 2 naming file and field, OUT untouched.

    (A NaN / Infinity reading is a number JSON carries: that frame alone is skipped, see above.)
    """
    sweep = _copy_arm_sweep(dataset, tmp_path)
    _edit_sweep_json(sweep, edit)
    assert collect_main([str(sweep), "--out", str(tmp_path / "out")]) == 2
    assert f"error: {sweep / 'sweep.json'}: field '{field}': {message}" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("drop, written_as_zero", [
    (lambda joints: joints.pop("arm_flex_joint"), lambda joints: joints.update(arm_flex_joint=0.0)),
    (lambda joints: joints.clear(), lambda joints: joints.update({k: 0.0 for k in joints})),
], ids=["one joint", "every joint"])
def test_joints_not_listed_keep_the_urdf_zero(dataset, clean_run, tmp_path, drop, written_as_zero):
    """DESIGN: "Joints not listed keep the URDF zero": frame 000001 without them = frame 000001 with them at 0.0."""
    runs = {}
    for name, edit in (("dropped", drop), ("zero", written_as_zero)):
        sweep = _copy_arm_sweep(dataset, tmp_path / name)
        _edit_sweep_json(sweep, lambda d, edit=edit: edit(d["frames"][1]["joints"]))
        rc, outcomes, labels = _collect([sweep], tmp_path / name / "out")
        assert rc == 0
        runs[name] = outcomes, labels
    assert runs["dropped"] == runs["zero"]
    outcomes, labels = runs["dropped"]
    clean_outcomes, clean_labels = clean_run
    assert (outcomes[("arm_00", FAULTY)], labels.get(f"arm_00/{FAULTY}.png")) != (
        clean_outcomes[("arm_00", FAULTY)], clean_labels[f"arm_00/{FAULTY}.png"])  # the zero moved the arm
    assert {k: v for k, v in outcomes.items() if k[1] != FAULTY} == {
        k: v for k, v in clean_outcomes.items() if k[1] != FAULTY}
    assert {k: v for k, v in labels.items() if FAULTY not in k} == {
        k: v for k, v in clean_labels.items() if FAULTY not in k}


def test_a_mimic_joint_not_listed_follows_its_master(dataset, clean_run, tmp_path):
    """hand_r_finger_joint mimics hand_l_finger_joint (multiplier 1): left out of every frame, nothing changes."""
    sweep = _copy_arm_sweep(dataset, tmp_path)
    _edit_sweep_json(sweep, lambda d: [f["joints"].pop("hand_r_finger_joint") for f in d["frames"]])
    rc, outcomes, labels = _collect([sweep], tmp_path / "out")
    assert rc == 0 and (outcomes, labels) == clean_run


# --------------------------------------------------------------------------------- 2. an interrupted run
#: Object sweeps without an SRN: the arm is subtracted as rendered from the URDF's meshes (no training).
KILL_OPTIONS = ("--arm-mask", "model")


@pytest.mark.parametrize("sweep_name", ["arm_00", "object_mug"],
                         ids=["during the arm sweeps", "during the object sweeps"])
def test_a_killed_run_resumes_to_the_outputs_of_an_uninterrupted_one(long_run, tmp_path, sweep_name):
    data, reference = long_run
    out = tmp_path / "out"
    frames = json.loads((data / "sweeps" / sweep_name / "sweep.json").read_text())["frames"]
    # Frame 1, not 0: frame 0 is always drawn as an overlay, written right after its label, and a kill in
    # that write would leave a temporary (the rerun clears it: see the test below).
    kill_at = out / "labels" / sweep_name / f"{frames[1]['id']}.png"
    with open(tmp_path / "stderr.txt", "wb") as stderr:
        process = subprocess.Popen([sys.executable, "-m", "rslos3d.collect", str(data), "--out", str(out),
                                    *KILL_OPTIONS],
                                   stdout=subprocess.DEVNULL, stderr=stderr)
        deadline = time.monotonic() + 120
        while not kill_at.exists():
            if process.poll() is not None or time.monotonic() > deadline:
                process.kill()
                pytest.fail(f"collect ended (exit {process.wait(timeout=30)}) before {kill_at} appeared: "
                            f"{(tmp_path / 'stderr.txt').read_text()[-2000:]}")
            time.sleep(0.002)
        process.send_signal(signal.SIGKILL)
        assert process.wait(timeout=30) == -signal.SIGKILL
    # Killed mid-sweep: some of its labels, no report; every file there is whole (written atomically).
    assert 2 <= len(list((out / "labels" / sweep_name).glob("*.png"))) < len(frames)
    assert not (out / "report.json").exists()
    for path in (out / "labels").rglob("*.png"):
        read_label(path)
    journaled = set()
    for path in (out / "journal").glob("*.jsonl"):
        for line in path.read_text().splitlines():
            try:
                journaled.add((path.stem, json.loads(line)["id"]))
            except json.JSONDecodeError:
                pass  # a line the kill tore
    left_by_kill = temporaries(out)

    assert collect_main([str(data), "--out", str(out), *KILL_OPTIONS]) == 0
    assert_same_outputs(out, reference, temporaries_allowed=True)
    report = json.loads((out / "report.json").read_text())
    assert report["resumed_frames"] == len(journaled) > 0
    assert set(temporaries(out)) <= set(left_by_kill)  # the rerun leaves none of its own


def test_a_rerun_clears_the_temporaries_a_killed_run_left(dataset, tmp_path):
    """A SIGKILL between write_bytes_atomic's write and rename leaves its temporary; the next run removes it."""
    out = tmp_path / "out"
    assert collect_main([str(dataset / "sweeps" / "arm_00"), "--out", str(out)]) == 0
    left = [out / "labels" / "arm_00" / f".{FAULTY}.png.k3j_9x2q.tmp", out / ".report.json.a8b7c6d5.tmp"]
    for path in left:
        path.write_bytes(b"\x89PNG\r\n\x1a\n half of it")
    assert temporaries(out) == sorted(left)
    assert collect_main([str(dataset / "sweeps" / "arm_00"), "--out", str(out)]) == 0
    assert temporaries(out) == []


def test_atomic_writes_name_their_temporaries_as_remove_temporaries_expects(tmp_path, monkeypatch):
    import tempfile

    made = []
    mkstemp = tempfile.mkstemp

    def recording_mkstemp(*args, **kwargs):
        made.append(mkstemp(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(tempfile, "mkstemp", recording_mkstemp)
    write_bytes_atomic(tmp_path / "labels" / "000000.png", b"whole")
    assert len(made) == 1 and TEMP_NAME_PATTERN.match(Path(made[-1][1]).name)
    assert Path(made[-1][1]).parent == tmp_path / "labels" and not Path(made[-1][1]).exists()
    # A killed writer's leftovers go; files that merely look alike stay.
    left = tmp_path / "labels" / f".{Path(made[-1][1]).name[1:]}"
    left.write_bytes(b"wh")
    keep = [tmp_path / "notes.tmp", tmp_path / ".notes.tmp", tmp_path / "labels" / ".000000.png.short.tmp"]
    for path in keep:
        path.write_bytes(b"mine")
    assert remove_temporaries(tmp_path) == [left] and not left.exists()
    assert all(p.exists() for p in keep) and (tmp_path / "labels" / "000000.png").read_bytes() == b"whole"
    assert temporaries(tmp_path / "absent") == []
