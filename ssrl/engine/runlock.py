"""One writer per run folder: advisory file locks that die with their process.

A lock is `flock` (POSIX) or `msvcrt.locking` (Windows) on a small file inside the run folder,
held for as long as the writer runs. The operating system drops it when the holding process
exits for any reason, SIGKILL and power-off included, so a crashed run never leaves a stale
lock to delete by hand. The file itself stays (deleting a lock file while another process has
it open would let two writers lock two different files); it holds the last holder's process
id, host and command line, for the message that refuses a second writer.

Two kinds of lock guard a run folder:

* the run lock, ``.lock``: held by the process that owns the folder (``run_exp1``, ``ssrl
  summarize``) for its whole life; a second one is refused at once;
* one follower lock per Follower, ``.lock-<follower>``: held by whichever process trains that
  Follower (the main process, or a worker of its pool) while it writes the Follower's
  checkpoint and files. A worker orphaned by a killed main process keeps its follower lock
  until it notices and stops (at its next trial boundary), so a run restarted at once waits
  for it instead of writing the same files beside it.

Locks are re-entrant within one thread (``run_exp1`` holds the run lock and calls
``finish_exp1``, which takes it too) and exclusive across threads and processes.
"""

from __future__ import annotations

import errno
import json
import os
import socket
import sys
import threading
import time
import warnings
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None  # type: ignore[assignment]
    import msvcrt

RUN_LOCK = ".lock"
# File systems that cannot lock at all (some network mounts): a warning, not a refusal, since
# refusing would make them unusable; the guarantee is then void and the docs say so.
_NO_LOCKS = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL}


class RunLockedError(RuntimeError):
    """Another process (or thread) is writing this run folder."""


def follower_lock_name(label: str) -> str:
    return f".lock-{label}"


_registry_guard = threading.Lock()
_held: dict[str, tuple[int, int, int]] = {}  # resolved path -> (fd, owner thread, depth)


def _try_lock(fd: int) -> bool:
    """True if the lock was taken, False if someone holds it; OSError for anything else."""
    try:
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        else:
            os.lseek(fd, 0, os.SEEK_SET)
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        return True
    except BlockingIOError:
        return False
    except OSError as e:
        if e.errno in (errno.EACCES, errno.EAGAIN, errno.EDEADLK):
            return False
        raise


def _holder(path: Path) -> str:
    try:
        info = json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        return "another process"
    if not isinstance(info, dict) or "pid" not in info:
        return "another process"
    cmd = info.get("argv")
    cmd = f", running {' '.join(map(str, cmd))!r}" if cmd else ""
    return (
        f"process {info.get('pid')} on {info.get('host', '?')} "
        f"(since {info.get('started', '?')}{cmd})"
    )


class RunLock:
    """An exclusive lock on `path`, released by `release()`, on exit, or when the process dies.

    `acquire(wait)` polls for up to `wait` seconds before refusing with `RunLockedError`, which
    names the holder. `what` says in that message what is locked ("run folder X").
    """

    def __init__(self, path: str | os.PathLike, what: str) -> None:
        self.path = Path(path)
        self.what = what
        self._key = str(self.path.resolve())
        self._locked = False

    def acquire(self, wait: float = 0.0) -> RunLock:
        me = threading.get_ident()
        with _registry_guard:
            held = _held.get(self._key)
            if held is not None:
                fd, owner, depth = held
                if owner != me:
                    raise RunLockedError(
                        f"{self.what} is in use by another thread of this process ({os.getpid()})"
                    )
                _held[self._key] = (fd, owner, depth + 1)
                self._locked = True
                return self
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise OSError(e.errno, f"cannot open the lock file {self.path}: {e.strerror}") from None
        deadline = time.monotonic() + wait
        try:
            while True:
                try:
                    taken = _try_lock(fd)
                except OSError as e:
                    if e.errno not in _NO_LOCKS:
                        raise OSError(e.errno, f"cannot lock {self.path}: {e.strerror}") from None
                    warnings.warn(
                        f"{self.path}: this file system does not support locks ({e.strerror}); "
                        "nothing stops a second process from writing the same run folder",
                        RuntimeWarning,
                        stacklevel=2,
                    )
                    taken = True
                if taken:
                    break
                if time.monotonic() >= deadline:
                    raise RunLockedError(
                        f"{self.what} is in use by {_holder(self.path)}; wait for it to finish or "
                        "stop it (its lock goes away with it), or use another run folder"
                    )
                time.sleep(0.05)
        except BaseException:
            os.close(fd)
            raise
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            "argv": sys.argv,
        }
        try:
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, (json.dumps(info) + "\n").encode())
        except OSError:
            pass  # the holder's details are for messages only; the lock itself is taken
        with _registry_guard:
            _held[self._key] = (fd, me, 1)
        self._locked = True
        return self

    def release(self) -> None:
        if not self._locked:
            return
        self._locked = False
        with _registry_guard:
            fd, owner, depth = _held[self._key]
            if depth > 1:
                _held[self._key] = (fd, owner, depth - 1)
                return
            del _held[self._key]
        # Closing the descriptor drops the lock; the file stays for the next holder.
        os.close(fd)

    def __enter__(self) -> RunLock:
        if not self._locked:
            self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def run_lock(run_dir: str | os.PathLike) -> RunLock:
    return RunLock(Path(run_dir) / RUN_LOCK, f"run folder {run_dir}")


def follower_lock(run_dir: str | os.PathLike, label: str) -> RunLock:
    return RunLock(
        Path(run_dir) / follower_lock_name(label), f"follower {label!r} of run folder {run_dir}"
    )
