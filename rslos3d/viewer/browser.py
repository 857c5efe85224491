"""Headless Chromium for the viewer: finding the executable and screenshotting a page (software WebGL).

Holds the ``CHROMIUM_*`` and ``SCREENSHOT_*`` constants, ``find_chromium`` and ``screenshot``, which
refuses a blank (one flat colour) canvas.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..imageio import read_rgb, write_bytes_atomic

#: Chromium executables tried, in order, by ``find_chromium``.
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
#: Headless Chromium with software WebGL (SwiftShader through ANGLE). Measured on Chromium 156
#: (Debian 12): these render meshcat's three.js scene; ``--use-gl=swiftshader`` instead gives a
#: blank white page. ``--user-data-dir`` (added per run) keeps concurrent runs apart.
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--hide-scrollbars", "--mute-audio")
#: Screenshot size (width, height) in pixels.
SCREENSHOT_SIZE_PX = (800, 600)
#: Virtual time Chromium lets the page run before the screenshot (ms): the scene is inline, so
#: it is drawn on the first animation frames; this leaves room for a slow machine.
SCREENSHOT_VIRTUAL_TIME_MS = 2000
#: Height of Meshcat's "Open Controls" bar at the page's top (HTML, drawn without WebGL), pixels:
#: the blank-canvas check looks below it.
SCREENSHOT_GUI_BAR_PX = 24
#: Wall-clock limit of one Chromium screenshot (s) (2-3 s measured on a loaded 2-core machine).
SCREENSHOT_TIMEOUT_S = 120.0


def find_chromium() -> str | None:
    """The first Chromium / Chrome executable on PATH (``CHROMIUM_NAMES``), or None."""
    return next((path for path in map(shutil.which, CHROMIUM_NAMES) if path), None)


def screenshot(html: str | Path, png: str | Path, size_px: tuple[int, int] = SCREENSHOT_SIZE_PX,
               chromium: str | None = None) -> Path:
    """Renders the page ``html`` with headless Chromium (software WebGL) to ``png`` (``size_px`` = width, height).

    Raises ``FileNotFoundError`` without Chromium and ``RuntimeError`` when Chromium fails or the
    screenshot is one flat colour (WebGL did not draw: a blank canvas).
    """
    chromium = chromium or find_chromium()
    if chromium is None:
        raise FileNotFoundError(f"no Chromium on PATH (tried {', '.join(CHROMIUM_NAMES)}); "
                                "scripts/setup.sh installs Debian's 'chromium'")
    html, png = Path(html).resolve(), Path(png).resolve()
    if not html.is_file():
        raise InputError(html, None, "an existing HTML file", "no such file")
    png.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="rslos3d-chromium-", ignore_cleanup_errors=True) as profile:
        partial = Path(profile) / "shot.png"
        command = [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={size_px[0]},{size_px[1]}",
                   f"--virtual-time-budget={SCREENSHOT_VIRTUAL_TIME_MS}", f"--screenshot={partial}", html.as_uri()]
        # A session of its own, so a run past the time limit is ended with every process it started.
        process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True, env={**os.environ, "HOME": profile}, start_new_session=True)
        try:
            _, stderr = process.communicate(timeout=SCREENSHOT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.communicate()
            raise RuntimeError(f"Chromium took more than {SCREENSHOT_TIMEOUT_S:g} s on {html}") from None
        if process.returncode != 0 or not partial.is_file():
            tail = " | ".join(stderr.strip().splitlines()[-3:])
            raise RuntimeError(f"Chromium (exit {process.returncode}) wrote no screenshot of {html}: {tail}")
        canvas = read_rgb(partial)[SCREENSHOT_GUI_BAR_PX:]
        if np.all(canvas == canvas[0, 0]):
            raise RuntimeError(f"Chromium's screenshot of {html} is one flat colour {tuple(canvas[0, 0])} below "
                               f"Meshcat's controls bar: WebGL did not draw (flags: {' '.join(CHROMIUM_FLAGS)})")
        write_bytes_atomic(png, partial.read_bytes())
    return png
