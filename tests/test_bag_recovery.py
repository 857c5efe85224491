"""Bag import of recordings cut short (a half MCAP, a ROS 1 bag without its index, a ROS 2 folder without a usable
metadata.yaml), plain .mcap files, and imports killed at any point (the sweep whole or absent)."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from bag_writing import HSR, MS, REALSENSE, T0_NS, Synth, run, standard_bag
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from rslos3d.imageio import read_depth_raw
from rslos3d.sweep import read_sweep


# --------------------------------------------------------------------------- feature: recordings cut short, plain .mcap
def long_synth(synth: Synth, frames: int) -> Synth:
    """``synth``'s 3 frames repeated to ``frames`` frames, 100 ms apart (a sweep long enough to cut in half)."""
    pick = [i % len(synth.rgb) for i in range(frames)]
    return replace(synth, rgb=[synth.rgb[i] for i in pick], depth_mm=[synth.depth_mm[i] for i in pick],
                   joints=[synth.joints[i] for i in pick], stamps_ns=[T0_NS + k * 100 * MS for k in range(frames)])


def _mcap_file(bag_folder: Path) -> Path:
    (storage,) = bag_folder.glob("*.mcap")
    return storage


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_a_half_mcap_imports_the_frames_before_the_cut_exactly(synth, tmp_path, compression, capsys):
    """A ROS 2 MCAP bag cut at 50 % of its bytes (a crash mid-recording): the frames before the cut are imported,
    identical to the same frames of the whole bag, and import.json / the console say what was lost."""
    frames = 20
    data = long_synth(synth, frames)
    bag = standard_bag(data, "mcap", HSR).write(tmp_path / "whole", zstd_chunks=compression == "zstd")
    assert run([bag, "--out", tmp_path / "whole_sweep"]) == 0
    whole = read_sweep(tmp_path / "whole_sweep")
    assert len(whole.frames) == frames

    cut = tmp_path / "cut"
    shutil.copytree(bag, cut)  # metadata.yaml and all: what the recorder left, rosbags refuses it (no end magic)
    storage = _mcap_file(bag).read_bytes()
    _mcap_file(cut).write_bytes(storage[: len(storage) // 2])
    capsys.readouterr()
    assert run([cut, "--out", tmp_path / "cut_sweep"]) == 0
    console = capsys.readouterr().out
    half = read_sweep(tmp_path / "cut_sweep")
    assert len(half.frames) >= 0.45 * frames
    assert [f.id for f in half.frames] == [f.id for f in whole.frames[: len(half.frames)]]
    for mine, theirs in zip(half.frames, whole.frames):
        assert mine.joints == theirs.joints and mine.stamp_s == theirs.stamp_s
        assert np.array_equal(half.load_rgb(mine), whole.load_rgb(theirs))
        assert np.array_equal(read_depth_raw(half.depth_path(mine.id)), read_depth_raw(whole.depth_path(theirs.id)))
    assert np.array_equal(half.camera.K, whole.camera.K)
    report = json.loads((tmp_path / "cut_sweep" / "import.json").read_text())
    (recovered,) = report["recovered"]
    assert recovered["file"] == str(_mcap_file(cut)) and "cut" in recovered["why"]
    assert recovered["last_s"] < whole.frames[-1].stamp_s
    assert "is cut short" in console and "frames after the cut are lost" in console


def test_a_plain_mcap_file_imports_like_its_bag_folder(synth, tmp_path):
    """A lone .mcap (as Foxglove and the mcap CLI write them, no metadata.yaml) is read front to back: the same sweep
    as rosbags gives for the bag folder, with the same topic options."""
    bag = standard_bag(synth, "mcap", REALSENSE).write(tmp_path / "bag")
    lone = tmp_path / "recording.mcap"
    shutil.copyfile(_mcap_file(bag), lone)
    assert run([bag, "--out", tmp_path / "from_folder", "--gripper-link", "hand_palm_link"]) == 0
    assert run([lone, "--out", tmp_path / "from_file", "--gripper-link", "hand_palm_link"]) == 0
    folder, file = read_sweep(tmp_path / "from_folder"), read_sweep(tmp_path / "from_file")
    for name in ("rgb", "depth"):
        assert [p.read_bytes() for p in sorted((tmp_path / "from_folder" / name).iterdir())] == \
               [p.read_bytes() for p in sorted((tmp_path / "from_file" / name).iterdir())]
    assert [f.joints for f in folder.frames] == [f.joints for f in file.frames]
    assert np.array_equal(folder.camera.T_link_camera, file.camera.T_link_camera)
    report = json.loads((tmp_path / "from_file" / "import.json").read_text())
    assert report["recovered"] == [] and report["topics"] == json.loads(
        (tmp_path / "from_folder" / "import.json").read_text())["topics"]
    assert run([lone, "--out", tmp_path / "x", "--rgb-topic", "/nope"]) == 2  # the same topic options and errors


def test_an_import_killed_at_any_point_leaves_the_sweep_whole_or_absent(synth, tmp_path):
    """kill -9 during an import (the bag read, frames written, the renames): the sweep folder is either absent or a
    whole sweep equal to a finished import's, and the next run finishes (what the killed one left is cleared)."""
    frames = 20
    bag = standard_bag(long_synth(synth, frames), "mcap", HSR).write(tmp_path / "bag")
    command = [sys.executable, "-m", "rslos3d.import_bag", str(bag), "--out"]
    started = time.monotonic()
    assert subprocess.run(command + [str(tmp_path / "whole")], capture_output=True).returncode == 0
    duration_s = time.monotonic() - started
    whole = read_sweep(tmp_path / "whole")
    for k, fraction in enumerate((0.4, 0.6, 0.75, 0.9, 0.97)):
        out = tmp_path / f"killed_{k}"
        process = subprocess.Popen(command + [str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(fraction * duration_s)
        process.send_signal(signal.SIGKILL)
        process.wait()
        if out.exists():  # finished before the kill: whole
            sweep = read_sweep(out)
            assert [f.id for f in sweep.frames] == [f.id for f in whole.frames]
            assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in (tmp_path / "whole").iterdir())
        assert subprocess.run(command + [str(out), "--force"], capture_output=True).returncode == 0
        assert len(read_sweep(out).frames) == frames
        assert not list(tmp_path.glob(f".killed_{k}.*"))  # nothing of the killed run is left behind


@pytest.mark.parametrize("fmt", ["sqlite3", "mcap"])
@pytest.mark.parametrize("metadata", ["missing", "stale"])
def test_a_ros2_bag_without_a_usable_metadata_yaml_imports_from_its_storage(synth, tmp_path, fmt, metadata):
    """The recorder died before (re)writing metadata.yaml: the storage files are read directly (sqlite3 through its
    tables, MCAP front to back), giving the sweep the whole bag gives, and import.json says why."""
    bag = standard_bag(synth, fmt, HSR).write(tmp_path / "bag")
    assert run([bag, "--out", tmp_path / "with_metadata"]) == 0
    (storage,) = [p for p in bag.iterdir() if p.suffix in (".db3", ".mcap")]
    if metadata == "missing":
        (bag / "metadata.yaml").unlink()
    else:  # a later split file the metadata of the earlier one does not list
        storage.rename(bag / f"later_split{storage.suffix}")
    assert run([bag, "--out", tmp_path / "without"]) == 0
    for name in ("rgb", "depth"):
        assert [p.read_bytes() for p in sorted((tmp_path / "with_metadata" / name).iterdir())] == \
               [p.read_bytes() for p in sorted((tmp_path / "without" / name).iterdir())]
    assert [f.joints for f in read_sweep(tmp_path / "with_metadata").frames] == \
           [f.joints for f in read_sweep(tmp_path / "without").frames]
    notes = json.loads((tmp_path / "without" / "import.json").read_text())["notes"]
    expected = "no metadata.yaml" if metadata == "missing" else "metadata.yaml is stale: it does not list later_split"
    assert any("read record by record, without its index or metadata" in n and expected in n for n in notes), notes


def test_a_ros1_bag_cut_short_is_reindexed_in_memory(synth, tmp_path, capsys):
    """A ROS 1 bag without its index (cut at 60 %: a crash before the recorder closed it) is read front to back, as
    ``rosbag reindex`` would: the frames before the cut come out as the whole bag's, import.json says what was cut."""
    frames = 12
    bag = standard_bag(long_synth(synth, frames), "ros1", HSR).write(tmp_path / "whole")
    assert run([bag, "--out", tmp_path / "whole_sweep"]) == 0
    whole = read_sweep(tmp_path / "whole_sweep")
    cut = tmp_path / "cut.bag"
    data = bag.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    assert run([cut, "--out", tmp_path / "cut_sweep"]) == 0
    part = read_sweep(tmp_path / "cut_sweep")
    assert 0.45 * frames <= len(part.frames) < frames
    for mine, theirs in zip(part.frames, whole.frames):
        assert mine.id == theirs.id and mine.joints == theirs.joints
        assert np.array_equal(part.load_rgb(mine), whole.load_rgb(theirs))
        assert np.array_equal(read_depth_raw(part.depth_path(mine.id)), read_depth_raw(whole.depth_path(theirs.id)))
    (recovered,) = json.loads((tmp_path / "cut_sweep" / "import.json").read_text())["recovered"]
    assert "cut inside" in recovered["why"] and recovered["last_s"] < whole.frames[-1].stamp_s


def test_the_storage_readers_register_message_types_rosbags_does_not_know(tmp_path):
    """A custom message type, recorded with its definition: read back from a sqlite3 folder without metadata.yaml
    (message_definitions table) and from a plain .mcap (channel schema), as rosbags' own reader gives it."""
    from rslos3d.bag import messages, open_bag

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg("float64 gain\nstring[] names", "my_pkg/msg/Tuning"))
    message = store.types["my_pkg/msg/Tuning"](gain=2.5, names=["a", "b"])
    read = {}
    for fmt in ("sqlite3", "mcap"):
        path = tmp_path / fmt
        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        with Writer2(path, version=9, storage_plugin=plugin) as writer:
            connection = writer.add_connection("/tuning", "my_pkg/msg/Tuning", typestore=store)
            writer.write(connection, 10**9, store.serialize_cdr(message, "my_pkg/msg/Tuning"))
        (path / "metadata.yaml").unlink()
        bag = path if fmt == "sqlite3" else next(path.glob("*.mcap"))
        with open_bag(bag) as reader:
            assert type(reader).__name__ != "AnyReader"  # the storage read directly
            ((topic, stamp, got, msgtype),) = list(messages(reader, ["/tuning"], bag))
        read[fmt] = (topic, stamp, got.gain, list(got.names), msgtype)
    assert read["sqlite3"] == read["mcap"] == ("/tuning", 10**9, 2.5, ["a", "b"], "my_pkg/msg/Tuning")
