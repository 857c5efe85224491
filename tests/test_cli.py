"""The command lines' shared error path (rslos3d.cli.run_cli) and the label overlays a person looks at."""

from __future__ import annotations

import numpy as np
import pytest

from rslos3d.cli import EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_OK, run_cli
from rslos3d.errors import ConfigError, InputError
from rslos3d.foreground import ForegroundConfig
from rslos3d.visualize import LABEL_COLORS, overlay_labels


def _raise(error: BaseException):
    def body():
        raise error
    return body


def test_bad_input_and_bad_config_are_one_line_and_exit_2(capsys):
    assert run_cli(_raise(InputError("sweep.json", "frames[0].id", "a string", 3))) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err == "error: sweep.json: field 'frames[0].id': expected a string, got 3\n"
    assert run_cli(_raise(ConfigError(ForegroundConfig(), "segmenter", "one of ('region',)",
                                      "regoin"))) == EXIT_BAD_INPUT
    assert capsys.readouterr().err.startswith("error: ForegroundConfig: field 'segmenter': expected one of")


def test_expected_types_are_bad_input_and_others_propagate(capsys):
    assert run_cli(_raise(LookupError("no cluster")), LookupError) == EXIT_BAD_INPUT
    assert "error: no cluster" in capsys.readouterr().err
    with pytest.raises(ZeroDivisionError):  # a bug keeps its traceback
        run_cli(_raise(ZeroDivisionError("bug")))


def test_exit_codes_pass_through_and_ctrl_c_says_how_to_resume(capsys):
    assert run_cli(lambda: None) == EXIT_OK
    assert run_cli(lambda: 1) == 1
    assert run_cli(_raise(KeyboardInterrupt())) == EXIT_INTERRUPTED
    assert "resumes" in capsys.readouterr().err


def test_overlay_keeps_the_texture_under_the_label_and_outlines_it():
    """A striped square labelled object: the stripes stay visible through the fill, the outline has the label colour."""
    rgb = np.full((120, 160, 3), 200, np.uint8)
    rgb[:, ::4] = 20  # dark stripes every 4 px
    labels = np.zeros((120, 160), np.uint8)
    labels[30:90, 40:120] = 2
    out = overlay_labels(rgb, labels).astype(int)
    inside = (slice(40, 80), slice(50, 110))
    contrast_before = np.ptp(rgb[inside].astype(int).mean(axis=2))
    contrast_after = np.ptp(out[inside].mean(axis=2))
    assert contrast_after >= 0.6 * contrast_before  # the fill is translucent
    assert tuple(out[30, 80]) == LABEL_COLORS[2]  # the outline, on the label's edge, in its colour
    assert tuple(out[30 - 1, 80]) == (0, 0, 0)  # the dark rim just outside it
    assert np.array_equal(out[:20], rgb[:20].astype(int))  # far from any label: the image as it was
