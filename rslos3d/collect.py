"""``python -m rslos3d.collect [DATASET_OR_SWEEP ...] --out OUT``: label every frame of the given sweeps.

With no input it runs on the embedded demo (rendered into demo/dataset on first use). This entry point takes OUT's
lock (``lock``: one run per output folder) before anything heavy is imported, so a second run on a busy folder, or
a folder that cannot be written, is refused in a fraction of a second; then it runs ``collect_cli``. Exit codes:
``exits``.
"""

from __future__ import annotations

import sys

from .errors import OutputError
from .exits import EXIT_CANNOT_WRITE, EXIT_LOCKED, sigterm_as_interrupt, stopped
from .lock import OutputLock, OutputLocked, output_argument


def main(argv: list[str] | None = None) -> int:
    """Runs ``collect``'s command line (``argv``: without the program name; None: ``sys.argv``'s)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    out = None if {"-h", "--help"} & set(argv) else output_argument(argv)
    if out is None:  # no output folder: nothing to lock (argparse says what is missing, or prints the help)
        from .collect_cli import main as run

        return run(argv)
    try:
        with sigterm_as_interrupt():  # also while the heavy modules load
            with OutputLock(out, "python -m rslos3d.collect " + " ".join(argv)):
                from .collect_cli import main as run

                return run(argv)
    except OutputLocked as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_LOCKED
    except OutputError as error:  # the lock cannot be written: a read-only or full OUT, refused before any work
        print(f"error: {error}", file=sys.stderr)
        return EXIT_CANNOT_WRITE
    except KeyboardInterrupt as interrupt:  # before collect_cli's own handling began (while it imported)
        return stopped(interrupt, " before any work")


if __name__ == "__main__":
    sys.exit(main())
