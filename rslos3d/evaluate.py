"""``python -m rslos3d.evaluate OUT [--gt DATASET ...]``: score ``collect``'s labels against the sweeps' ``gt/``.

Writes ``OUT/evaluation.json`` (per image, per sweep, overall), ``OUT/evaluation.md`` and the
per-object plot. Without ``--gt`` the sweeps are the ones ``OUT/report.json`` names. The scores
are ``rslos3d.evaluation``'s.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .cli import run_cli
from .evaluation import PASS1_FOLDER, evaluate, markdown, plot_per_object
from .imageio import write_json_atomic, write_text_atomic
from .report import read_report


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m rslos3d.evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="a collect output folder")
    parser.add_argument("--gt", type=Path, nargs="+",
                        help="dataset or sweep folders with gt/ (default: the sweeps OUT/report.json names)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli(lambda: _evaluate(args))


def _evaluate(args: argparse.Namespace) -> int:
    gt = args.gt or [Path(s.root) for s in read_report(args.out).sweeps.values() if s.root is not None]
    evaluation = evaluate(args.out, gt)
    pass1 = evaluate(args.out, gt, PASS1_FOLDER) if (args.out / PASS1_FOLDER).is_dir() else None
    if pass1 is not None:
        evaluation["pass1"] = {"overall": pass1["overall"]}
    write_json_atomic(args.out / "evaluation.json", evaluation)
    text = markdown(evaluation, pass1)
    write_text_atomic(args.out / "evaluation.md", text)
    if evaluation["overall"]["per_object"]:
        plot_per_object({"this run": evaluation}, args.out)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
