"""One run per output folder: ``OUT/rslos3d.lock``, a lease that names its holder.

A run that writes an output folder (``collect``) creates the lock file exclusively, with its pid, host, command and
start time, and rewrites it every ``REFRESH_S`` while it lives (a thread), so any host that shares the folder can
tell a live holder from a dead one: a lock not refreshed for ``LEASE_S`` is stale, and so is one of this host
whose process is gone (its pid not running, or running a later process: the start time in /proc differs). A second
run on the folder refuses with ``OutputLocked`` naming the holder; a stale lock is taken over, and said so.

The standard library only: ``python -m rslos3d.collect`` takes the lock before it imports torch or Open3D, so a
refusal comes in a fraction of a second. The holder removes the lock when it ends (a folder the lock created, left
empty, goes with it).
"""

from __future__ import annotations

import errno
import json
import os
import secrets
import socket
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from .errors import OutputError, cannot_write

LOCK_FILE = "rslos3d.lock"
LOCK_FORMAT = "rslos3d.lock/1"
REFRESH_S = 5.0
"""How often the holder rewrites its lock (its ``refreshed`` time), s."""
LEASE_S = 60.0
"""A lock not refreshed for this long is stale from any host, s: 12 missed refreshes (a stalled network file system,
a suspended machine) before another host may take the folder over. Clocks of hosts that share a folder are assumed
to agree far better than this (NTP)."""
READ_RETRY_S = 1.0
"""A lock file found empty or torn is read again for this long (its creator is between create and write), s."""


class OutputLocked(Exception):
    """The output folder is held by a live run (``exits.EXIT_LOCKED``); the message names the holder."""


@dataclass(frozen=True)
class Holder:
    """What a lock file says: the run that holds the folder."""

    pid: int
    host: str
    command: str
    started: float
    """When the lock was taken, s since the epoch."""
    refreshed: float
    """When the holder last rewrote it, s since the epoch."""
    token: str
    """Random, per acquisition: tells this holder's lock from a later one of the same pid."""
    process_start: int | None = None
    """The holder's start time in clock ticks since boot (Linux /proc/PID/stat), to tell its pid from a reused one."""

    def stale(self, now: float) -> str | None:
        """Why this lock is stale (its holder is gone), or None while it may be alive."""
        if self.host == socket.gethostname():
            if not _running(self.pid):
                return f"its holder, pid {self.pid}, is no longer running"
            if self.process_start is not None and _process_start(self.pid) not in (None, self.process_start):
                return f"pid {self.pid} now belongs to another process"
        if now - self.refreshed > LEASE_S:
            return f"it was last refreshed {now - self.refreshed:.0f} s ago (lease {LEASE_S:.0f} s)"
        return None

    def describe(self, now: float) -> str:
        started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.started))
        return (f"{self.command} (pid {self.pid} on host {self.host}, started {started}, lock refreshed "
                f"{max(0.0, now - self.refreshed):.0f} s ago)")


class OutputLock:
    """The lock of one output folder, held by this process (``with OutputLock(out, "collect"):``).

    Re-entrant within a process: the CLI takes it before its heavy imports, and ``pipeline.collect`` (also called as
    a library) takes it again; only the outer one releases it. ``taken_over``: the stale holder replaced, if any.
    """

    _held: dict[Path, OutputLock] = {}
    _held_guard = threading.Lock()

    def __init__(self, out: str | Path, command: str):
        self.out = Path(out)
        self.path = self.out / LOCK_FILE
        self.command = command
        self.taken_over: tuple[Holder, str] | None = None
        self._holder: Holder | None = None
        self._outer: OutputLock | None = None
        self._created_folder = False
        self._stop = threading.Event()
        self._refresher: threading.Thread | None = None

    # ------------------------------------------------------------------------------------------------ acquire
    def acquire(self) -> OutputLock:
        """Takes the folder (creating it), or raises ``OutputLocked`` naming the live holder; ``OutputError`` when the
        folder cannot be written (read-only, full)."""
        key = self.out.resolve()
        with OutputLock._held_guard:
            outer = OutputLock._held.get(key)
            if outer is not None:
                self._outer = outer
                return self
            self._take()
            OutputLock._held[key] = self
        self._refresher = threading.Thread(target=self._refresh, name="rslos3d-lock", daemon=True)
        self._refresher.start()
        return self

    def _take(self) -> None:
        try:
            self._created_folder = not self.out.exists()
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            if cannot_write(error):
                raise OutputError(self.out, error) from None
            raise
        for _ in range(10):  # each pass: create it, or find a live holder, or set a stale one aside and try again
            now = time.time()
            holder = Holder(os.getpid(), socket.gethostname(), self.command, now, now, secrets.token_hex(8),
                            _process_start(os.getpid()))
            if self._create(holder):
                self._holder = holder
                return
            found = self._read()
            if found is None:
                continue  # removed in between
            why = found.stale(time.time()) if isinstance(found, Holder) else found
            if why is None:
                assert isinstance(found, Holder)
                raise OutputLocked(f"{self.out} is in use by another run: {found.describe(time.time())}; wait for it "
                                   f"to end or use another output folder ({self.path} names the holder; a lock whose "
                                   "holder is gone is taken over)")
            if self._set_aside(found):
                self.taken_over = (found, why) if isinstance(found, Holder) else None
                print(f"warning: taking over {self.path}: "
                      + (f"{found.describe(time.time())}: {why}" if isinstance(found, Holder) else why),
                      file=sys.stderr)
        raise OutputLocked(f"{self.path}: could not be taken (other runs keep taking it over); try again")

    def _create(self, holder: Holder) -> bool:
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            return False
        except OSError as error:
            if cannot_write(error):
                raise OutputError(self.path, error) from None
            raise
        try:
            with os.fdopen(fd, "w") as handle:
                handle.write(_encode(holder))
                handle.flush()
                os.fsync(handle.fileno())
        except OSError as error:
            self.path.unlink(missing_ok=True)
            if cannot_write(error):
                raise OutputError(self.path, error) from None
            raise
        return True

    def _read(self) -> Holder | str | None:
        """The holder the lock file names; a string (why it is stale) for a file that stays unreadable; None: gone."""
        deadline = time.monotonic() + READ_RETRY_S
        while True:
            try:
                text = self.path.read_text()
                mtime = self.path.stat().st_mtime
            except FileNotFoundError:
                return None
            try:
                data = json.loads(text)
                if data.pop("format") != LOCK_FORMAT:
                    raise ValueError
                return Holder(**data)
            except (ValueError, TypeError, KeyError, AttributeError):
                if time.monotonic() > deadline:
                    if time.time() - mtime > LEASE_S:
                        return f"it is not a lock file rslos3d can read, last written {time.time() - mtime:.0f} s ago"
                    raise OutputLocked(f"{self.path}: a lock file that is not rslos3d's ({LOCK_FORMAT}), written "
                                       f"{time.time() - mtime:.0f} s ago; remove it if no run uses {self.out}") \
                        from None
                time.sleep(0.05)

    def _set_aside(self, stale: Holder | str) -> bool:
        """Moves the stale lock out of the way (atomically: of several runs taking it over, one moves it); False when
        what was moved is not the lock found stale (another run took it first: it is put back)."""
        aside = self.path.with_name(f".{LOCK_FILE}.{os.getpid()}.{secrets.token_hex(4)}.stale")
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:
            return False
        moved = _decode(aside)
        if isinstance(stale, Holder) and (moved is None or moved.token != stale.token):
            try:  # a fresh lock of another run: back where it was
                os.link(aside, self.path)
            except OSError:
                pass
            aside.unlink(missing_ok=True)
            return False
        aside.unlink(missing_ok=True)
        return True

    # ------------------------------------------------------------------------------------------------ hold
    def _refresh(self) -> None:
        while not self._stop.wait(REFRESH_S):
            assert self._holder is not None
            current = _decode(self.path)
            if current is None or current.token != self._holder.token:
                print(f"warning: {self.path} was taken over by another run while this one held it "
                      f"({'removed' if current is None else current.describe(time.time())})", file=sys.stderr)
                return
            holder = Holder(**{**asdict(self._holder), "refreshed": time.time()})
            temporary = self.path.with_name(f".{LOCK_FILE}.{os.getpid()}.new")
            try:
                temporary.write_text(_encode(holder))
                os.replace(temporary, self.path)
            except OSError:  # a full disk: the lease ages; the run's own writes say what is wrong
                temporary.unlink(missing_ok=True)
                continue
            self._holder = holder

    def release(self) -> None:
        """Removes the lock (if it is still this run's); the folder too when the lock made it and it is empty."""
        if self._outer is not None:
            self._outer = None
            return
        if self._holder is None:
            return
        self._stop.set()
        if self._refresher is not None:
            self._refresher.join()
        with OutputLock._held_guard:
            OutputLock._held.pop(self.out.resolve(), None)
        current = _decode(self.path)
        if current is not None and current.token == self._holder.token:
            self.path.unlink(missing_ok=True)
        self._holder = None
        if self._created_folder:
            try:
                self.out.rmdir()
            except OSError as error:  # not empty: the run's outputs
                if error.errno not in (errno.ENOTEMPTY, errno.EEXIST, errno.ENOENT):
                    raise

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _encode(holder: Holder) -> str:
    return json.dumps({"format": LOCK_FORMAT, **asdict(holder)}, indent=2) + "\n"


def _decode(path: Path) -> Holder | None:
    try:
        data = json.loads(path.read_text())
        data.pop("format")
        return Holder(**data)
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return None


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _process_start(pid: int) -> int | None:
    """``pid``'s start time in clock ticks since boot (field 22 of /proc/PID/stat); None where unknown."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    try:
        return int(text[text.rindex(")") + 2:].split()[19])
    except (ValueError, IndexError):
        return None


def output_argument(argv: list[str], flag: str = "--out") -> Path | None:
    """The value of ``flag`` in a command line (``--out X`` or ``--out=X``; the last one given, as argparse takes it);
    None without one (argparse then says what is missing)."""
    value = None
    for i, arg in enumerate(argv):
        if arg == "--":
            break
        if arg == flag and i + 1 < len(argv):
            value = argv[i + 1]
        elif arg.startswith(flag + "="):
            value = arg[len(flag) + 1:]
    return Path(value) if value else None
