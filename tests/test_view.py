"""The Meshcat viewer end to end on a tiny collect output: the scene's geometry, bad input, the server's
clean-up, and the static page rendered by headless Chromium (geometry drawn vs. an empty page)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from rslos3d import view
from rslos3d.collect import main as collect_main
from rslos3d.errors import InputError
from rslos3d.geometry import project
from rslos3d.imageio import read_label, read_rgb
from rslos3d.robot import RobotModel
from rslos3d.sweep import read_sweep
from rslos3d.synth.__main__ import main as synth_main
from rslos3d.transforms import apply_T, inv_T
from rslos3d.viewer import browser
from rslos3d.viewer.browser import find_chromium, screenshot
from rslos3d.viewer.meshcat_scene import meshcat_server, static_html, write_static_html
from rslos3d.viewer.scene import Scene, ViewConfig, build_scene, subsample

#: The test clouds' colours, chosen far from everything else the page draws (background, grid, robot, object).
MUG_RGB = (255, 0, 255)
BRICK_RGB = (0, 200, 0)
#: A screenshot pixel "is" a colour when every channel is within this of it (anti-aliasing, blending).
COLOUR_TOLERANCE = 40


@pytest.fixture(scope="module")
def collected(tmp_path_factory) -> Path:
    """A collect output of a 1-frame synthetic dataset (arm, background and mug sweeps, 160x120; the URDF
    arm mask, so no SRN is trained), plus two small fused clouds written the way fusion writes them."""
    import open3d as o3d

    data = tmp_path_factory.mktemp("view_data")
    assert synth_main(["--out", str(data), "--frames", "1", "--size", "160x120", "--objects", "mug",
                       "--arm-sweeps", "1", "--background-frames", "1"]) == 0
    out = tmp_path_factory.mktemp("view_out")
    assert collect_main([str(data), "--out", str(out), "--arm-mask", "model"]) == 0
    clouds = out / "clouds"
    clouds.mkdir(exist_ok=True)
    angle = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    height = np.linspace(0, 0.1, 20)
    a, h = np.meshgrid(angle, height)
    mug = np.column_stack([0.04 * np.cos(a.ravel()), 0.04 * np.sin(a.ravel()), h.ravel()])  # a 4 cm x 10 cm shell
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(mug))
    cloud.colors = o3d.utility.Vector3dVector(np.tile(np.array(MUG_RGB) / 255.0, (len(mug), 1)))
    assert o3d.io.write_point_cloud(str(clouds / "mug.ply"), cloud)
    box = o3d.geometry.TriangleMesh.create_box(0.08, 0.05, 0.12)
    box.paint_uniform_color(np.array(BRICK_RGB) / 255.0)
    assert o3d.io.write_triangle_mesh(str(clouds / "brick_mesh.ply"), box)
    assert o3d.io.write_point_cloud(str(clouds / "brick.ply"), box.sample_points_uniformly(500))
    return out


@pytest.fixture(scope="module")
def chromium() -> str:
    """Chromium's path; a test needing it is skipped on a user's machine without it, and fails in CI."""
    path = find_chromium()
    if path is None:
        if os.environ.get("CI"):
            pytest.fail("Chromium is missing; scripts/setup.sh installs Debian's 'chromium' and CI must run it")
        pytest.skip("no Chromium on PATH (scripts/setup.sh installs it)")
    return path


def _children() -> set[int]:
    """Process ids whose parent is this process (zombies included: a child not waited for is a leak too)."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == os.getpid():
            found.add(int(stat.parent.name))
    return found


def test_scene_shows_the_first_object_frame_in_the_base_frame(collected):
    scene = build_scene(collected)
    frame = scene.frame
    # arm_00 comes first in the report; the default is the first labelled frame of the first object sweep.
    assert next(iter(json.loads((collected / "report.json").read_text())["sweeps"])) == "arm_00"
    assert frame is not None and frame.name == "object_mug/000000" and frame.object == "mug"
    assert scene.notes == ()
    sweep = read_sweep(json.loads((collected / "report.json").read_text())["sweeps"]["object_mug"]["root"])
    robot = RobotModel(sweep.robot.urdf)
    assert set(frame.T_base_link) == set(robot.link_names)
    T_base_link = robot.forward_kinematics(robot.joint_vector(sweep.frames[0].joints))
    np.testing.assert_allclose(frame.T_base_camera, robot.camera_pose(T_base_link, sweep.camera), atol=1e-12)
    # Every point maps back onto a pixel of its own label, and every labelled pixel with depth is there.
    labels = read_label(collected / "labels" / "object_mug" / "000000.png")
    depth_m = sweep.load_depth_m(sweep.frames[0])
    for points, value in ((frame.robot_points_base, 1), (frame.object_points_base, 2)):
        uv, z_m = project(apply_T(inv_T(frame.T_base_camera), points.astype(np.float64)), sweep.camera)
        u, v = np.rint(uv).astype(int).T
        assert np.all(labels[v, u] == value)
        np.testing.assert_allclose(z_m, depth_m[v, u], atol=1e-5)
        assert len(points) == np.sum((labels == value) & np.isfinite(depth_m)) > 10
    # The frustum: four spokes from the camera centre to the image corners at the named depth, then the rim.
    config = ViewConfig()
    spokes_camera = apply_T(inv_T(frame.T_base_camera), frame.frustum_base[:4].reshape(-1, 3)).reshape(4, 2, 3)
    np.testing.assert_allclose(spokes_camera[:, 0], 0, atol=1e-12)
    np.testing.assert_allclose(spokes_camera[:, 1, 2], config.frustum_depth_m, atol=1e-12)
    corners_uv, _ = project(spokes_camera[:, 1], sweep.camera)
    w, h = sweep.camera.width, sweep.camera.height
    np.testing.assert_allclose(corners_uv, [[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]],
                               atol=1e-9)
    np.testing.assert_allclose(frame.frustum_base[4:, 0], frame.frustum_base[:4, 1])  # the rim joins the corners


def test_clouds_lie_side_by_side_with_the_named_gaps(collected):
    import open3d as o3d

    scene = build_scene(collected)
    config = scene.config
    assert [c.name for c in scene.clouds] == ["brick", "mug"]
    brick, mug = scene.clouds
    assert brick.mesh_faces is not None and len(brick.mesh_faces) == 12 and mug.mesh_faces is None
    np.testing.assert_allclose(mug.points_gripper,
                               np.asarray(o3d.io.read_point_cloud(str(collected / "clouds" / "mug.ply")).points),
                               atol=1e-6)  # drawn as fused: only the slot moves them
    assert np.all(mug.colors_rgb == MUG_RGB)
    (b_lo, b_hi), (m_lo, m_hi) = brick.bounds_scene(), mug.bounds_scene()
    assert m_lo[0] - b_hi[0] == pytest.approx(config.cloud_gap_m)  # along +x, the named gap between boxes
    assert b_lo[2] == pytest.approx(0) and m_lo[2] == pytest.approx(0)  # standing on the base plane
    assert (b_lo[1] + b_hi[1]) / 2 == pytest.approx((m_lo[1] + m_hi[1]) / 2)  # one row
    frame_lo, _ = scene.frame.bounds_base()
    assert frame_lo[1] - max(b_hi[1], m_hi[1]) == pytest.approx(config.cloud_row_gap_m)  # beside the frame
    assert b_lo[0] == pytest.approx(frame_lo[0])


def test_points_are_subsampled_to_the_named_maximum(collected):
    scene = build_scene(collected, config=ViewConfig(max_frame_points=40, max_cloud_points=100))
    robot_n, object_n = scene.frame.labelled_points
    drawn_robot, drawn_object = len(scene.frame.robot_points_base), len(scene.frame.object_points_base)
    assert robot_n + object_n > 40 and drawn_robot + drawn_object <= 40
    assert drawn_robot >= 1 and drawn_object >= 1
    assert abs(drawn_robot / 40 - robot_n / (robot_n + object_n)) < 0.05  # shared in proportion
    assert [len(c.points_gripper) for c in scene.clouds] == [100, 100]
    assert subsample(np.arange(10), 3).tolist() == [0, 4, 9]  # evenly, ends kept, deterministic


def test_bad_input_is_named_or_left_out_with_a_note(collected, tmp_path):
    with pytest.raises(InputError, match=r"report\.json: expected a collect report"):
        build_scene(tmp_path)
    with pytest.raises(InputError,
                       match=r"field '--frame': expected a labelled frame of the report: object_mug/000000, "
                                         r"arm_00/000000, background_00/000000, got object_mug/999"):
        build_scene(collected, "object_mug/999")
    with pytest.raises(InputError, match=r"field '--frame': expected SWEEP/ID, e.g. object_mug/000000, got mug"):
        build_scene(collected, "mug")
    assert build_scene(collected, "arm_00/000000").frame.object is None  # any labelled frame may be chosen

    # The sweep folder moved: the frame is left out with a note naming it; the clouds are still shown.
    out = tmp_path / "moved"
    shutil.copytree(collected, out)
    report = json.loads((out / "report.json").read_text())
    report["sweeps"]["object_mug"]["root"] = str(tmp_path / "gone" / "object_mug")
    (out / "report.json").write_text(json.dumps(report))
    scene = build_scene(out)
    assert scene.frame is None and [c.name for c in scene.clouds] == ["brick", "mug"]
    assert len(scene.notes) == 1 and "frame object_mug/000000 left out" in scene.notes[0]
    assert str(tmp_path / "gone" / "object_mug") in scene.notes[0] and "moved or deleted" in scene.notes[0]

    # No clouds (fusion not run): the frame alone, and the CLI says so.
    shutil.rmtree(out / "clouds")
    report["sweeps"]["object_mug"]["root"] = (json.loads((collected / "report.json").read_text())
                                              ["sweeps"]["object_mug"]["root"])
    (out / "report.json").write_text(json.dumps(report))
    scene = build_scene(out)
    assert scene.clouds == () and scene.frame is not None
    assert scene.notes == (f"no fused clouds in {out / 'clouds'} (fusion has not run): only the frame is shown",)
    (out / "labels" / "object_mug" / "000000.png").unlink()  # a label file gone: that frame is left out
    assert "labels/object_mug/000000.png: expected an existing image file" in build_scene(out).notes[0]
    assert view.main([str(out), "--frame", "nope/1", "--html", str(tmp_path / "x.html")]) == 2
    assert not (tmp_path / "x.html").exists()
    (out / "report.json").write_text("{}")
    with pytest.raises(InputError, match=r"report\.json: field 'format': expected 'rslos3d.report/1'"):
        build_scene(out)


def test_static_page_is_written_and_no_server_is_left_running(collected, tmp_path, capsys):
    before = _children()
    with meshcat_server() as vis:
        process = vis.window.server_proc
        assert process.poll() is None and process.pid in _children()
    assert process.poll() is not None
    html = tmp_path / "view.html"
    assert view.main([str(collected), "--html", str(html)]) == 0
    printed = capsys.readouterr().out
    assert "clouds: brick (500 points, mesh), mug (1200 points)" in printed and "frame: object_mug/000000" in printed
    page = html.read_text()
    assert page.count("viewer.handle_command_bytearray") > 20 and "MeshCat.Viewer" in page  # scene and three.js inline
    assert "viewer.connect(" not in page and "127.0.0.1" not in page  # self-contained: no server needed to open it
    assert write_static_html(collected, tmp_path / "again.html") == tmp_path / "again.html"
    assert not list(tmp_path.glob(".*.tmp"))
    assert _children() == before


def test_server_runs_until_ctrl_c(collected):
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    # Started with SIGINT ignored, as a shell's background job is (and as this suite's process can pass on):
    # Ctrl-C still stops the server.
    process = subprocess.Popen([sys.executable, "-m", "rslos3d.view", str(collected), "--port", str(port)],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        lines = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not any(logged.startswith("meshcat: ") for logged in lines):
            line = process.stdout.readline()
            assert line, f"view exited early: {''.join(lines)}"
            lines.append(line)
        url = next(logged for logged in lines if logged.startswith("meshcat: ")).split()[1]
        assert url == f"http://127.0.0.1:{port}/static/"
        with urllib.request.urlopen(url, timeout=30) as response:
            assert response.status == 200 and b"meshcat" in response.read().lower()
        process.send_signal(signal.SIGINT)
        try:
            rest, _ = process.communicate(timeout=60)  # reads its output meanwhile: a full pipe cannot stall its exit
        except subprocess.TimeoutExpired:
            process.kill()
            rest, _ = process.communicate()
            pytest.fail(f"view did not stop within 60 s of SIGINT; its output: {''.join(lines)}{rest}")
        assert process.returncode == 0 and "stopped" in rest
        with pytest.raises(OSError):  # the server went with it
            urllib.request.urlopen(url, timeout=5)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def _pixels_near(image: np.ndarray, rgb: tuple[int, int, int]) -> int:
    return int(np.sum(np.all(np.abs(image.astype(int) - rgb) <= COLOUR_TOLERANCE, axis=-1)))


def test_chromium_renders_the_page_and_an_empty_page_shows_nothing(collected, chromium, tmp_path, monkeypatch):
    scene = build_scene(collected)
    pages = {"scene": scene, "empty": Scene((), None)}
    counts = {}
    for name, page_scene in pages.items():
        html = tmp_path / f"{name}.html"
        html.write_text(static_html(page_scene))
        image = read_rgb(screenshot(html, tmp_path / f"{name}.png", (400, 300), chromium=chromium))
        assert image.shape == (300, 400, 3)
        counts[name] = {"mug": _pixels_near(image, MUG_RGB), "brick": _pixels_near(image, BRICK_RGB),
                        "object": _pixels_near(image, scene.config.object_rgb),
                        "robot": _pixels_near(image, scene.config.robot_rgb)}
    print(counts)
    # The mug is drawn twice (its slot and at the gripper), the brick once; the frame's points in their label colours.
    assert counts["scene"]["mug"] > 150 and counts["scene"]["brick"] > 50
    assert counts["scene"]["object"] > 3 and counts["scene"]["robot"] > 50
    assert all(v <= 2 for v in counts["empty"].values())  # only the background: nothing of the scene's colours
    # A blank canvas is refused: the flags Chromium 156 draws no WebGL with give one flat colour.
    monkeypatch.setattr(browser, "CHROMIUM_FLAGS",
                        ("--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader"))
    with pytest.raises(RuntimeError, match=r"one flat colour .* WebGL did not draw"):
        screenshot(tmp_path / "scene.html", tmp_path / "blank.png", (400, 300), chromium=chromium)
    assert not (tmp_path / "blank.png").exists()


def test_view_cli_makes_the_readme_screenshot(collected, chromium, tmp_path, capsys):
    png = tmp_path / "view.png"
    assert view.main([str(collected), "--screenshot", str(png), "--size", "320x240"]) == 0
    assert read_rgb(png).shape == (240, 320, 3) and (tmp_path / "view.html").is_file()
    assert f"screenshot: {png}" in capsys.readouterr().out


class _RecordingVisualizer:
    """Stands in for ``meshcat.Visualizer``: records each path's object (geometry, material) and transform."""

    def __init__(self, path: str = "", log: dict | None = None):
        self.path, self.log = path, log if log is not None else {}

    def __getitem__(self, name: str) -> _RecordingVisualizer:
        return _RecordingVisualizer(f"{self.path}/{name}" if not name.startswith("/") else name, self.log)

    def set_object(self, geometry, material=None) -> None:
        self.log.setdefault(self.path, {})["object"] = (geometry, material)

    def set_transform(self, matrix) -> None:
        self.log.setdefault(self.path, {})["transform"] = np.asarray(matrix)

    def set_property(self, key, value) -> None:
        pass

    def delete(self) -> None:
        self.log.clear()


def test_robot_meshes_are_drawn_at_the_frame_pose_under_their_links(collected):
    """The URDF's visual meshes, in link frames under each link's node (its FK pose), see-through."""
    import meshcat.geometry as mg

    from rslos3d.viewer.meshcat_scene import show

    scene = build_scene(collected)
    frame = scene.frame
    sweep = read_sweep(json.loads((collected / "report.json").read_text())["sweeps"]["object_mug"]["root"])
    robot = RobotModel(sweep.robot.urdf)
    assert len(frame.robot_visuals) == len(robot.visual_meshes) > 0
    posed = robot.posed_visual_meshes(frame.T_base_link)
    for visual, (link, mesh) in zip(frame.robot_visuals, posed, strict=True):
        assert visual.link == link
        np.testing.assert_allclose(apply_T(frame.T_base_link[link], visual.vertices_link.astype(np.float64)),
                                   mesh.vertices, atol=1e-5)
    vis = _RecordingVisualizer()
    show(scene, vis)
    for index, visual in enumerate(frame.robot_visuals):
        geometry, material = vis.log[f"/frame/links/{visual.link}/visual/{index}"]["object"]
        assert isinstance(geometry, mg.TriangularMeshGeometry) and len(geometry.faces) == len(visual.faces)
        assert material.transparent and material.opacity == scene.config.robot_mesh_opacity
        np.testing.assert_allclose(vis.log[f"/frame/links/{visual.link}"]["transform"], frame.T_base_link[visual.link])
