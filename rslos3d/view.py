"""``python -m rslos3d.view OUT``: a collect output in Meshcat — fused object clouds, one frame's robot, camera and
labels in 3D.

The scene (``build_scene``, pure apart from reading ``OUT``) is a frozen ``Scene`` of numpy arrays
in one frame, the *scene frame*: the robot's base frame (its URDF root link) for the shown frame.
It holds

- every fused object cloud of ``OUT/clouds/<object>.ply`` (gripper frame, + ``<object>_mesh.ply``
  when present), laid out in a row along the scene's +x with a gap between them, beside the robot
  on the base plane;
- for one labelled frame (default: the first labelled frame of the first object sweep): the
  link frames from forward kinematics, the camera frustum, and that frame's depth points
  labelled robot (1) and object (2), back-projected and mapped to the base frame.

``show`` pushes a scene into a Meshcat visualizer (paths ``/meshcat/clouds/<object>``,
``/meshcat/frame/...``); ``write_static_html`` writes the self-contained page that collect
saves as ``OUT/view.html``; ``screenshot`` renders such a page with headless Chromium (software
WebGL) and refuses a blank result.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from .cli import EXIT_FAILED, EXIT_OK, run_cli
from .errors import InputError
from .imageio import write_text_atomic
from .viewer.browser import SCREENSHOT_SIZE_PX, screenshot
from .viewer.meshcat_scene import meshcat_server, show, static_html
from .viewer.scene import Scene, build_scene


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m rslos3d.view", description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path, help="a collect output folder (report.json, labels/, clouds/)")
    parser.add_argument("--frame", help="the frame to show in 3D, SWEEP/ID (default: the first labelled frame of "
                                        "the first object sweep)")
    parser.add_argument("--html", type=Path,
                        help="write the self-contained page to FILE and exit (no server left running)")
    parser.add_argument("--screenshot", type=Path, metavar="PNG",
                        help="also render the page with headless Chromium to PNG (with --html, or beside PNG as .html)")
    parser.add_argument("--size", default=f"{SCREENSHOT_SIZE_PX[0]}x{SCREENSHOT_SIZE_PX[1]}",
                        help="screenshot size WIDTHxHEIGHT in pixels (default %(default)s)")
    parser.add_argument("--port", type=int, help="the Meshcat web page's port (default: the first free from 7000)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli(lambda: _view(args))


def _view(args: argparse.Namespace) -> int:
    size = _parse_size(args.size)
    scene = build_scene(args.out, args.frame)
    for note in scene.notes:
        print(f"note: {note}")
    print(_summary(scene))
    try:
        if args.html is not None or args.screenshot is not None:
            html = args.html or args.screenshot.with_suffix(".html")
            write_text_atomic(html, static_html(scene, args.port))
            print(f"page: {html}")
            if args.screenshot is not None:
                print(f"screenshot: {screenshot(html, args.screenshot, size)}")
            return EXIT_OK
        # Ctrl-C (SIGINT) stops the server even where the parent started us with SIGINT ignored (a background job of
        # a non-interactive shell, some test runners): Python keeps an inherited SIG_IGN otherwise.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            with meshcat_server(args.port) as vis:
                show(scene, vis)
                print(f"meshcat: {vis.url()}  (Ctrl-C to stop)", flush=True)
                while True:
                    time.sleep(3600)
        except KeyboardInterrupt:  # the server is gone with the context
            print("stopped")
        return EXIT_OK
    except (FileNotFoundError, RuntimeError) as error:  # no browser, the Meshcat server did not start
        print(f"error: {error}", file=sys.stderr)
        return EXIT_FAILED


def _parse_size(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() and int(p) > 0 for p in parts):
        raise InputError(None, "--size", "WIDTHxHEIGHT in pixels, e.g. 800x600", text)
    return int(parts[0]), int(parts[1])


def _summary(scene: Scene) -> str:
    clouds = ", ".join(f"{c.name} ({len(c.points_gripper)} points{', mesh' if c.mesh_faces is not None else ''})"
                       for c in scene.clouds) or "none"
    if scene.frame is None:
        frame = "none"
    else:
        robot, obj = scene.frame.labelled_points
        frame = (f"{scene.frame.name}: {len(scene.frame.T_base_link)} link frames, {robot} robot and {obj} object "
                 f"points (drawn {len(scene.frame.robot_points_base)} + {len(scene.frame.object_points_base)})")
    return f"clouds: {clouds}\nframe: {frame}"


if __name__ == "__main__":
    sys.exit(main())
