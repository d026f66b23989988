"""Safe saved files: npz + JSON, written atomically, read without pickle.

Writes go to a temporary file in the same folder, are flushed to disk, then renamed over the
target (and the folder flushed too), so a crash, a SIGKILL or a full disk mid-write leaves the
previous file intact. A failed write raises `WriteError` naming the file; the temporary file is
removed. Reads never unpickle, and a damaged file gives a `ValueError` naming the file and what
is wrong with it, not a traceback from inside numpy or zipfile.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

TMP_SUFFIX = ".tmp"  # temporary files are ".<name>.<random>.tmp" beside their target


def _umask() -> int:
    # Linux shows the umask; elsewhere it can only be read by setting it (and back at once).
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


# mkstemp creates 0600 files; saved results get the permissions any other file would get.
_FILE_MODE = 0o666 & ~_umask()


class WriteError(OSError):
    """Writing a file failed (disk full, folder gone, no permission); the old file is intact."""

    def __str__(self) -> str:
        return str(self.args[1]) if len(self.args) > 1 else super().__str__()


def _fsync_dir(folder: Path) -> None:
    # The rename is durable only once the folder's entry is on disk (power loss, not SIGKILL).
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return  # not possible on every platform (Windows); the write itself succeeded
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write(path: str | os.PathLike, write) -> None:
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
    except OSError as e:
        raise _write_error(path, e) from None
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
            if hasattr(os, "fchmod"):
                os.fchmod(f.fileno(), _FILE_MODE)
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError) and not isinstance(e, WriteError):
            raise _write_error(path, e) from None
        raise
    _fsync_dir(path.parent)


def _write_error(path: Path, e: OSError) -> WriteError:
    reason = e.strerror or str(e)
    return WriteError(
        e.errno,
        f"cannot write {path}: {reason}"
        + (f"; the previous {path.name} is left as it was" if path.exists() else ""),
    )


def atomic_savez(path: str | os.PathLike, arrays: Mapping[str, np.ndarray]) -> None:
    """Writes arrays to a compressed .npz atomically. Object arrays are refused (no pickle)."""
    clean = {}
    for k, v in arrays.items():
        a = np.asarray(v)
        if a.dtype == object:
            raise TypeError(f"array {k!r} has dtype object, which would need pickle")
        clean[k] = a
    _atomic_write(path, lambda f: np.savez_compressed(f, **clean))


def load_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Reads every array of an .npz, never unpickling; damage gives an error naming the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise ValueError("a bare .npy array, not an npz archive")
        with z:
            return {k: z[k] for k in z.files}
    except PermissionError as e:
        raise PermissionError(e.errno, f"{path}: cannot read ({e.strerror})") from None
    except ValueError as e:
        # numpy reads anything that is neither zip nor .npy as a pickle, which it then refuses.
        if "Object arrays" in str(e):
            raise ValueError(f"{path}: holds pickled objects, which ssrl never loads") from None
        if "pickled data" in str(e):
            e = "neither an npz archive nor an npy array"
        raise ValueError(f"{path}: truncated or corrupted npz file ({e})") from None
    except Exception as e:
        # A damaged archive fails in many ways (BadZipFile, zlib.error, EOFError, ValueError
        # from a bad header, MemoryError from a garbled size, ...): all mean the same here.
        raise ValueError(
            f"{path}: truncated or corrupted npz file ({type(e).__name__}: {e})"
        ) from None


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    _atomic_write(path, lambda f: f.write(text.encode()))


def atomic_write_json(path: str | os.PathLike, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a folder, not a JSON file") from None


def check_format_version(path: str | os.PathLike, found: Any, expected: int, what: str) -> None:
    """Refuses a saved file of another format version, naming the file and both versions."""
    if isinstance(found, bool) or found != expected:
        raise ValueError(
            f"{path}: {what} format version {found!r}; this version of ssrl reads version "
            f"{expected} only"
        )


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Deletes temporary files a killed writer left in `folder`; call only as its sole writer."""
    removed = []
    for p in Path(folder).glob(f".*{TMP_SUFFIX}"):
        if p.is_file():
            try:
                p.unlink()
                removed.append(p)
            except OSError:
                pass
    return removed
