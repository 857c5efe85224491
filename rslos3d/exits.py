"""The exit codes every ``python -m rslos3d.<command>`` returns, and SIGTERM turned into a Ctrl-C.

Light on purpose (the standard library only): ``collect`` refuses a locked output folder, or one it cannot write,
with these codes before it imports torch or Open3D. docs/cli/README.md lists the codes.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

EXIT_OK = 0
#: The command ran and failed: a check found a problem (``calib check``), a tool it needs could not run (the browser),
#: every worker of the run was lost.
EXIT_FAILED = 1
#: Bad input the user can fix: a malformed file, a config field out of range (one ``error:`` line names it).
EXIT_BAD_INPUT = 2
#: An output could not be written: the disk is full, the quota used up, the folder read-only (sysexits'
#: EX_CANTCREAT). What was written is whole and journaled; the same command resumes once there is room.
EXIT_CANNOT_WRITE = 73
#: The output folder is in use by another live run (its lock, ``lock.LOCK_FILE``, names it; sysexits' EX_TEMPFAIL).
EXIT_LOCKED = 75
#: 128 + SIGINT, as shells report a Ctrl-C.
EXIT_INTERRUPTED = 130
#: 128 + SIGTERM: a scheduler (Slurm, Kubernetes, systemd) stopped the run; it stopped as a Ctrl-C stops it.
EXIT_TERMINATED = 143


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread: a ``KeyboardInterrupt``, so every clean-up a Ctrl-C runs (workers
    stopped, writes finished, the journal flushed) runs for it too."""


def stopped(interrupt: KeyboardInterrupt, what: str) -> int:
    """Says on stderr how the run stopped (``interrupted`` or ``terminated (SIGTERM)``, then ``what``) and returns
    its exit code (``EXIT_INTERRUPTED`` / ``EXIT_TERMINATED``)."""
    terminated = isinstance(interrupt, Terminated)
    print(f"{'terminated (SIGTERM)' if terminated else 'interrupted'}{what}", file=sys.stderr)
    return EXIT_TERMINATED if terminated else EXIT_INTERRUPTED


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """While inside, SIGTERM raises ``Terminated`` in the main thread (outside the main thread: no change)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminate(signum: int, frame: object) -> None:
        raise Terminated(f"signal {signum} (SIGTERM)")

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
