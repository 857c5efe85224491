"""The viewer's Meshcat side: drawing a ``Scene`` into a visualizer, a server process of our own, the static page.

Holds ``show`` (the scene's paths under ``/meshcat``, the initial camera), its drawing helpers
(point clouds, meshes, line segments, text sprites), ``meshcat_server`` (a server subprocess that
is always cleaned up), ``static_html`` and ``write_static_html`` (the self-contained page collect
saves as ``OUT/view.html``).
"""

from __future__ import annotations

import atexit
import functools
import html
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager, redirect_stdout
from io import StringIO
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..imageio import write_text_atomic
from ..report import read_report
from ..transforms import apply_T, make_T
from .scene import Cloud, Scene, ViewConfig, _bounds, build_scene, floor_grid_lines

#: How long to wait for the Meshcat server to print its URLs, and for each of its replies (s).
SERVER_START_TIMEOUT_S = 30.0
SERVER_REPLY_TIMEOUT_S = 120.0
#: Meshcat's default camera: vertical field of view (three.js PerspectiveCamera(75, ...)), degrees.
MESHCAT_FOV_DEG = 75.0
#: Direction (scene frame, any length) from the scene's centre to the initial viewpoint: front-right, above.
VIEW_DIRECTION_SCENE = np.array([1.0, -0.8, 0.7])


def _meshcat():
    """The meshcat package, imported without the DeprecationWarning its server module raises on pyzmq >= 17."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat
        import meshcat.geometry
    return meshcat


def show(scene: Scene, vis) -> None:
    """Draws ``scene`` into the Meshcat visualizer ``vis`` (replacing what is under its path).

    Paths, under ``vis`` (``/meshcat``): ``clouds/<object>/points`` (+ ``mesh``, ``views``: its viewing directions,
    green for a planned sweep, ``hand``: the gripper frame's triad), ``cloud_labels/<object>``,
    ``frame/links/<link>`` (triads; the link's URDF visual meshes under ``visual/<i>``), ``frame/skeleton``,
    ``frame/camera/frustum`` (+ ``label``), ``frame/points/robot``, ``frame/points/object`` and ``frame/held/<object>``
    (the held object's fused cloud at the gripper pose) and ``floor`` (a grid on the base plane). The whole scene is
    shifted so its centre is at Meshcat's origin, where the camera orbits and first looks.
    """
    mg = _meshcat().geometry
    config = scene.config
    vis.delete()
    for path, rgb in (("top_color", config.background_top_rgb), ("bottom_color", config.background_bottom_rgb)):
        vis["/Background"].set_property(path, [c / 255.0 for c in rgb])  # the viewer takes 0-1
    for index, cloud in enumerate(scene.clouds):
        node = vis["clouds"][cloud.name]
        node.set_transform(np.asarray(cloud.T_scene_gripper, dtype=np.float64))
        _draw_cloud(node, cloud, config, mg)
        if cloud.view_rays_gripper is not None:  # where it was seen from, and the hand's frame (its origin)
            node["views"].set_object(_line_segments(cloud.view_rays_gripper, config.planned_view_ray_rgb
                                                    if cloud.planned else config.view_ray_rgb, mg))
            node["hand"].set_object(mg.triad(config.triad_length_m))
        # The label in the scene frame, above the cloud; every other one higher, so neighbours' names never overlap.
        lo, hi = _bounds(apply_T(np.asarray(cloud.T_scene_gripper, dtype=np.float64), cloud.points_gripper))
        lift = config.label_size_m / 4 * (1 + index % 2)
        _draw_label(vis["cloud_labels"][cloud.name], cloud.name,
                    np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] + lift]), config, mg)
    frame = scene.frame
    if frame is not None:
        node = vis["frame"]
        for link, T_base_link in frame.T_base_link.items():
            node["links"][link].set_object(mg.triad(config.triad_length_m))
            node["links"][link].set_transform(np.asarray(T_base_link, dtype=np.float64))
        for index, visual in enumerate(frame.robot_visuals):  # under its link's node: drawn at the link's pose
            material = mg.MeshLambertMaterial(color=_hex(visual.rgb or config.robot_mesh_rgb), transparent=True,
                                              opacity=config.robot_mesh_opacity, depthWrite=False)
            geometry = mg.TriangularMeshGeometry(np.asarray(visual.vertices_link, np.float64), visual.faces)
            node["links"][visual.link]["visual"][str(index)].set_object(geometry, material)
        if frame.link_pairs:
            segments = np.array([[frame.T_base_link[p][:3, 3], frame.T_base_link[c][:3, 3]]
                                 for p, c in frame.link_pairs])
            node["skeleton"].set_object(_line_segments(segments, config.skeleton_rgb, mg))
        node["camera"]["frustum"].set_object(_line_segments(frame.frustum_base, config.frustum_rgb, mg))
        _draw_label(node["camera"]["label"], frame.name, frame.T_base_camera[:3, 3] + [0, 0, config.label_size_m / 3],
                    config, mg)
        for name, points, rgb in (("robot", frame.robot_points_base, config.robot_rgb),
                                  ("object", frame.object_points_base, config.object_rgb)):
            if len(points):
                colors = np.tile(np.asarray(rgb, np.float32) / 255.0, (len(points), 1))
                node["points"][name].set_object(mg.PointCloud(np.asarray(points, np.float32).T, colors.T,
                                                              size=config.frame_point_size_m))
        held = scene.cloud(frame.object) if frame.object else None
        if held is not None:
            node["held"][held.name].set_transform(np.asarray(frame.T_base_link[frame.gripper_link], dtype=np.float64))
            _draw_cloud(node["held"][held.name], held, config, mg)
    # Meshcat's own 20 m grid and 0.5 m axes: replaced by a floor grid the size of the scene (a grid
    # reaching behind the camera also loses its lines in Chromium's software WebGL).
    for path in ("/Grid", "/Axes"):
        vis[path].set_property("visible", False)
    bounds = scene.bounds()
    if bounds is not None:
        vis["floor"].set_object(_line_segments(floor_grid_lines(bounds, config.floor_step_m), config.floor_rgb, mg))
        centre = (bounds[0] + bounds[1]) / 2
        radius = max(float(np.linalg.norm(bounds[1] - bounds[0])) / 2, config.floor_step_m)
        vis.set_transform(make_T(t=-centre))  # Meshcat's camera orbits its origin: put the scene's centre there
        distance = config.view_margin * radius / math.sin(math.radians(MESHCAT_FOV_DEG) / 2)
        x, y, z = VIEW_DIRECTION_SCENE / np.linalg.norm(VIEW_DIRECTION_SCENE) * distance
        # The camera sits in Meshcat's y-up "rotated" frame: scene (x, y, z) is (x, z, -y) there.
        vis["/Cameras/default/rotated/<object>"].set_property("position", [float(x), float(z), float(-y)])


def _draw_cloud(node, cloud: Cloud, config: ViewConfig, mg) -> None:
    if len(cloud.points_gripper):
        colors = np.asarray(cloud.colors_rgb, np.float32) / 255.0
        node["points"].set_object(mg.PointCloud(np.asarray(cloud.points_gripper, np.float32).T, colors.T,
                                                size=config.cloud_point_size_m))
    if cloud.mesh_vertices_gripper is not None:
        colors = None if cloud.mesh_colors_rgb is None else np.asarray(cloud.mesh_colors_rgb, np.float32) / 255.0
        material = mg.MeshLambertMaterial(vertexColors=colors is not None,
                                          color=0xFFFFFF if colors is not None else _hex(config.cloud_rgb))
        node["mesh"].set_object(mg.TriangularMeshGeometry(cloud.mesh_vertices_gripper, cloud.mesh_faces, colors),
                                material)


def _line_segments(segments: np.ndarray, rgb: tuple[int, int, int], mg):
    """A Meshcat LineSegments object of (S, 2, 3) segments, one colour."""
    positions = np.asarray(segments, dtype=np.float32).reshape(-1, 3)
    colors = np.tile(np.asarray(rgb, np.float32) / 255.0, (len(positions), 1))
    return mg.LineSegments(mg.PointsGeometry(positions.T, colors.T), mg.LineBasicMaterial(vertexColors=True))


def _draw_label(node, text: str, position: np.ndarray, config: ViewConfig, mg) -> None:
    """A text sprite (always facing the viewer) centred at ``position`` (3,) in ``node``'s parent frame."""

    class TextTexture(mg.Texture):  # meshcat 0.3.2's viewer draws "_text" textures; its Python side has no class
        def lower(self, object_data):
            return {"uuid": self.uuid, "type": "_text", "text": text, "font_size": 64, "font_face": "sans-serif"}

    class SpriteMaterial(mg.GenericMaterial):
        _type = "SpriteMaterial"

    class Sprite(mg.Object):
        _type = "Sprite"

    material = SpriteMaterial(map=TextTexture(), transparent=True)
    node.set_object(Sprite(mg.Box([1.0, 1.0, 1.0]), material))  # the geometry is ignored: a sprite is a square
    placement = make_T(t=position)  # not rigid: the scale sets the sprite's size in metres
    placement[:3, :3] *= config.label_size_m
    node.set_transform(placement)


def _hex(rgb: tuple[int, int, int]) -> int:
    return (int(rgb[0]) << 16) | (int(rgb[1]) << 8) | int(rgb[2])


_SERVER_SCRIPT = """
import sys
from meshcat.servers.zmqserver import ZMQWebSocketBridge
bridge = ZMQWebSocketBridge(port=int(sys.argv[1]) if sys.argv[1] else None)
print("zmq_url=" + bridge.zmq_url, flush=True)
print("web_url=" + bridge.web_url, flush=True)
try:
    bridge.run()
except KeyboardInterrupt:
    pass
"""


@contextmanager
def meshcat_server(port: int | None = None) -> Iterator:
    """A Meshcat server process of our own (web page on ``port``, default: the first free from 7000) and a
    ``meshcat.Visualizer`` connected to it; the process is killed on exit (and at interpreter exit).
    """
    import zmq

    meshcat = _meshcat()
    with tempfile.TemporaryFile() as log:  # the server's output: its URLs, then websocket notices (never read back)
        process = subprocess.Popen([sys.executable, "-u", "-c", _SERVER_SCRIPT, "" if port is None else str(int(port))],
                                   stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        cleanup = functools.partial(_kill, process)  # its own object: unregistering it leaves other servers' alone
        atexit.register(cleanup)
        try:
            urls = _server_urls(process, log)
            if urls is None:
                log.seek(0)
                tail = log.read().decode("utf-8", "replace").strip().splitlines()[-3:]
                if port is not None and any("in use" in line.lower() for line in tail):
                    raise InputError(None, "--port", "a free TCP port", port)
                raise RuntimeError(f"the Meshcat server did not start within {SERVER_START_TIMEOUT_S:g} s: "
                                   f"{' | '.join(tail)}")
            with redirect_stdout(StringIO()):  # meshcat prints its URL itself; the caller says it
                vis = meshcat.Visualizer(zmq_url=urls[0])
            vis.window.zmq_socket.setsockopt(zmq.RCVTIMEO, int(SERVER_REPLY_TIMEOUT_S * 1000))
            vis.window.server_proc = process  # where meshcat keeps the server it starts itself
            try:
                yield vis
            finally:
                vis.window.zmq_socket.close(linger=0)
        finally:
            cleanup()
            atexit.unregister(cleanup)


def _server_urls(process: subprocess.Popen, log) -> tuple[str, str] | None:
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    while time.monotonic() < deadline:
        log.seek(0)
        lines = log.read().decode("utf-8", "replace").splitlines()
        zmq_url = next((line.split("=", 1)[1] for line in lines if line.startswith("zmq_url=")), None)
        web_url = next((line.split("=", 1)[1] for line in lines if line.startswith("web_url=")), None)
        if zmq_url and web_url:
            return zmq_url, web_url
        if process.poll() is not None:
            return None
        time.sleep(0.05)
    return None


def _kill(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.kill()
    process.wait()


def static_html(scene: Scene, port: int | None = None) -> str:
    """The self-contained Meshcat page (three.js and the scene inline) of ``scene``."""
    with meshcat_server(port) as vis:
        show(scene, vis)
        return vis.static_html()


def write_static_html(out: str | Path, html_path: str | Path, frame: str | None = None) -> Path:
    """Builds the scene of collect output ``out`` and writes its self-contained Meshcat page to ``html_path``
    (atomically). Returns ``html_path``. Raises ``InputError`` as ``build_scene`` does.
    """
    html_path = Path(html_path)
    page = static_html(build_scene(out, frame))
    panel = quality_panel(Path(out), html_path.parent)
    page = page.replace("</body>", panel + "</body>", 1) if "</body>" in page else page + panel
    write_text_atomic(html_path, page)
    return html_path


def quality_panel(out: Path, page_folder: Path) -> str:
    """A panel for the page (HTML, fixed at its top right, folded): per object sweep of ``out``'s report.json its
    predicted IoU and every frame's (with its interval), each frame linked to its overlay where it has one (links
    relative to ``page_folder``); empty where the report has no predictions."""
    try:
        report = read_report(out)
    except InputError:
        return ""
    rows = []
    for name, entry in report.sweeps.items():
        if not entry.quality or entry.quality.get("predicted_iou") is None:
            continue
        frames = []
        for o in entry.outcomes:
            if o.predicted_iou is None:
                continue
            text = f"{html.escape(o.id)} {o.predicted_iou:.2f}"
            if o.predicted_iou_interval:
                text += f" [{o.predicted_iou_interval[0]:.2f}, {o.predicted_iou_interval[1]:.2f}]"
            overlay = out / "overlays" / name / f"{o.id}.png"
            if overlay.exists():
                link = html.escape(os.path.relpath(overlay, page_folder))
                text = f'<a href="{link}" style="color:#9cf">{text}</a>'
            if o.status != "labelled":
                text += " (skipped)"
            elif o.object_px == 0:
                text += " (no object label: not counted)"
            frames.append(f"<li>{text}</li>")
        reasons = "".join(f"<div style='color:#fc9'>record again: {html.escape(r)}</div>"
                          for r in entry.quality.get("re_record") or ())
        rows.append(f"<details><summary>{html.escape(name)}: predicted IoU {entry.quality['predicted_iou']:.2f}"
                    f"</summary>{reasons}<ul style='margin:0;padding-left:1.2em'>{''.join(frames)}</ul></details>")
    if not rows:
        return ""
    return ("<div id='rslos3d-quality' style='position:fixed;top:8px;right:8px;max-height:80vh;overflow:auto;"
            "background:rgba(0,0,0,0.75);color:#eee;font:12px sans-serif;padding:6px 10px;border-radius:4px'>"
            "<details><summary><b>Predicted label quality</b> (no gt needed)</summary>" + "".join(rows) +
            "</details></div>")
