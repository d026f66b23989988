"""Per-step records in chunks: appended as a run goes, read back as one set of arrays.

A Follower's step records live in the folder ``steps_<follower>/`` of its run folder, one npz
file per checkpoint interval, ``chunk-<first>-<end>.npz`` for the trials first..end-1. Each chunk
holds its trials' rows (JSON), their step counts and every per-step array; the key ``path``
has one row more per trial than it has steps (the cart before its first step). A chunk is
written atomically before the checkpoint that counts its trials, so a checkpoint writes only
what is new, and the history never has to sit in memory.

`read_steps` is the one reader: every consumer (metrics, figures, replays, videos, summaries)
gets the arrays of the whole run with ``step_offsets``/``path_offsets``, exactly as the older
single-file layout (``steps_<follower>.npz``, still read) held them.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ssrl.storage import atomic_savez, load_npz, remove_stale_temporaries

CHUNK_FORMAT_VERSION = 1
_CHUNK = re.compile(r"^chunk-(\d{7})-(\d{7})\.npz$")
PATH_KEY = "path"  # steps + 1 rows per trial; every other key has one row per step


def steps_folder(run_dir: str | os.PathLike, label: str) -> Path:
    return Path(run_dir) / f"steps_{label}"


def single_file(run_dir: str | os.PathLike, label: str) -> Path:
    """The layout before chunks: one npz per Follower, written when it finished."""
    return Path(run_dir) / f"steps_{label}.npz"


def list_chunks(folder: Path) -> list[tuple[int, int, Path]]:
    """(first, end, path) of every chunk in `folder`, in order; gaps or overlaps are errors."""
    if not folder.is_dir():
        return []
    found = []
    for p in folder.iterdir():
        m = _CHUNK.match(p.name)
        if m:
            found.append((int(m[1]), int(m[2]), p))
    found.sort()
    expected = 0
    for first, end, p in found:
        if first != expected or end <= first:
            raise ValueError(
                f"{folder}: step-record chunks do not follow on ({p.name} after trial "
                f"{expected}); the run folder is damaged"
            )
        expected = end
    return found


class ChunkWriter:
    """Appends one Follower's trials to its chunk folder, one chunk per `flush()`.

    Opening it with `keep` trials (what the checkpoint holds) removes chunks beyond them,
    which a run killed between writing a chunk and its checkpoint leaves; they are re-run.
    """

    def __init__(self, folder: Path, keep: int) -> None:
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(folder)  # the caller holds the Follower's lock: ours alone
        held = 0
        for _first, end, p in list_chunks(folder):
            if end <= keep:
                held = end
            else:
                p.unlink()  # ours: written after the checkpoint we resume from
        if held != keep:
            raise ValueError(
                f"{folder}: the step records hold {held} trials but the checkpoint {keep}"
            )
        self.next_trial = keep
        self._rows: list[dict] = []
        self._arrays: list[dict[str, np.ndarray]] = []

    def add(self, row: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
        """One trial: its row and per-step arrays (copied: the caller's buffers are reused)."""
        self._rows.append(dict(row))
        self._arrays.append({k: np.array(v) for k, v in arrays.items()})

    @property
    def pending(self) -> int:
        return len(self._rows)

    def flush(self) -> None:
        """Writes the trials added since the last flush as one chunk (atomically)."""
        if not self._rows:
            return
        first, end = self.next_trial, self.next_trial + len(self._rows)
        out = {
            "rows": np.array(json.dumps(self._rows)),
            "steps": np.array([len(a[PATH_KEY]) - 1 for a in self._arrays], np.int64),
            "chunk": np.array(json.dumps({"format_version": CHUNK_FORMAT_VERSION})),
        }
        for k in self._arrays[0]:
            out[f"step.{k}"] = np.concatenate([a[k] for a in self._arrays])
        atomic_savez(self.folder / f"chunk-{first:07d}-{end:07d}.npz", out)
        self.next_trial = end
        self._rows.clear()
        self._arrays.clear()


def _read_chunk(path: Path, first: int, end: int) -> tuple[list[dict], dict[str, np.ndarray]]:
    d = load_npz(path)
    try:
        meta = json.loads(str(d["chunk"]))
        if meta.get("format_version") != CHUNK_FORMAT_VERSION:
            raise ValueError(f"chunk format version {meta.get('format_version')!r}")
        rows = json.loads(str(d["rows"]))
        steps = d["steps"].astype(np.int64)
        if not isinstance(rows, list) or len(rows) != end - first or steps.shape != (len(rows),):
            raise ValueError(f"holds {len(rows)} rows for trials {first}..{end - 1}")
        arrays = {k[len("step.") :]: v for k, v in d.items() if k.startswith("step.")}
        n = int(steps.sum())
        for k, v in arrays.items():
            want = n + len(rows) if k == PATH_KEY else n
            if len(v) != want:
                raise ValueError(f"per-step array {k!r} has {len(v)} rows, expected {want}")
    except (KeyError, TypeError, AttributeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a step-record chunk ({type(e).__name__}: {e})") from None
    except ValueError as e:
        raise ValueError(f"{path}: {e}".replace(f"{path}: {path}: ", f"{path}: ")) from None
    return rows, {"steps": steps, **arrays}


def _chunk_rows(path: Path, first: int, end: int) -> list[dict]:
    """Only the rows of a chunk (its arrays stay on disk)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            rows = json.loads(str(z["rows"]))
    except Exception as e:  # damage shows in many ways; the full read names it precisely
        _read_chunk(path, first, end)
        raise ValueError(f"{path}: unreadable rows ({type(e).__name__}: {e})") from None
    if not isinstance(rows, list) or len(rows) != end - first:
        raise ValueError(f"{path}: holds {len(rows)} rows for trials {first}..{end - 1}")
    return rows


def read_rows(
    run_dir: str | os.PathLike, label: str, n_trials: int | None = None, check: bool = False
) -> list[dict]:
    """The trial rows the chunks hold (the first `n_trials` of them); `check` reads and checks
    every chunk's arrays too (as a resumed run does, so that damage is found before work)."""
    rows: list[dict] = []
    for first, end, p in list_chunks(steps_folder(run_dir, label)):
        if n_trials is not None and first >= n_trials:
            break
        rows += _read_chunk(p, first, end)[0] if check else _chunk_rows(p, first, end)
    return rows if n_trials is None else rows[:n_trials]


def read_steps(
    run_dir: str | os.PathLike, label: str, keys: Sequence[str] | None = None
) -> dict[str, np.ndarray]:
    """Every per-step array of one Follower's run, with ``step_offsets``/``path_offsets``.

    Reads the chunks, or the older single ``steps_<label>.npz``; an error names what is missing
    or damaged.
    """
    folder = steps_folder(run_dir, label)
    if not folder.is_dir():
        old = single_file(run_dir, label)
        if old.is_file():
            return load_npz(old)
        raise FileNotFoundError(f"{folder}: no step records for follower {label!r}")
    chunks = list_chunks(folder)
    # Step counts and array names first (a small read per chunk), so that each array is
    # allocated once and filled chunk by chunk: reading needs no second copy of the history.
    index = [_chunk_index(p) for _, _, p in chunks]
    counts = [steps for steps, _ in index]
    steps = np.concatenate(counts) if counts else np.zeros(0, np.int64)
    n = int(steps.sum())
    out = {
        "step_offsets": np.concatenate([[0], np.cumsum(steps)]).astype(np.int64),
        "path_offsets": np.concatenate([[0], np.cumsum(steps + 1)]).astype(np.int64),
    }
    names: set[str] | None = None
    # An array added by a later version (the identifiability flags) is kept only where every
    # chunk has it: a run begun before it and resumed after reads as one without it.
    optional = {k for k in OPTIONAL_KEYS if not all(k in held for _, held in index)}
    at = at_path = 0
    for (first, end, p), count in zip(chunks, counts, strict=True):
        _, arrays = _read_chunk(p, first, end)
        if not np.array_equal(arrays.pop("steps"), count):
            raise ValueError(f"{p}: its step counts changed while it was read")
        arrays = {
            k: v for k, v in arrays.items() if (keys is None or k in keys) and k not in optional
        }
        if names is None:
            names = set(arrays)
            for k, v in arrays.items():
                rows = n + len(steps) if k == PATH_KEY else n
                out[k] = np.empty((rows, *v.shape[1:]), v.dtype)
        elif set(arrays) != names:
            raise ValueError(f"{p}: holds per-step arrays {sorted(arrays)}, not {sorted(names)}")
        m = int(count.sum())
        for k, v in arrays.items():
            lo = at_path if k == PATH_KEY else at
            out[k][lo : lo + len(v)] = v
        at, at_path = at + m, at_path + m + len(count)
    return out


def _chunk_index(path: Path) -> tuple[np.ndarray, set[str]]:
    """A chunk's step counts and the names of its per-step arrays, without loading those."""
    try:
        with np.load(path, allow_pickle=False) as z:
            names = {k[len("step.") :] for k in z.files if k.startswith("step.")}
            return np.asarray(z["steps"], dtype=np.int64), names
    except Exception as e:  # damage shows in many ways; name the file and what happened
        raise ValueError(
            f"{path}: truncated or corrupted step-record chunk ({type(e).__name__}: {e})"
        ) from None


# -- the identifiability flags of a run made before the probe (`posthoc`) ---------------------

IDENTIFIED_FORMAT_VERSION = 1
IDENTIFIED_KEY = "identified"
# Per-step arrays that older runs lack (see `read_steps`).
OPTIONAL_KEYS = (IDENTIFIED_KEY,)


def identified_path(run_dir: str | os.PathLike, label: str) -> Path:
    """The side file of a Follower's `identified` flags, replayed after the run."""
    return Path(run_dir) / f"identified_{label}.npz"


def save_identified(
    run_dir: str | os.PathLike,
    label: str,
    identified: np.ndarray,
    step_offsets: np.ndarray,
    meta: Mapping | None = None,
) -> Path:
    """Writes the side file atomically: the flags, the step offsets they belong to, and a JSON
    header with the format version (no pickle)."""
    flags = np.asarray(identified, np.int8)
    offsets = np.asarray(step_offsets, np.int64)
    if flags.shape != (int(offsets[-1]),):
        raise ValueError(f"{flags.shape[0]} flags for {int(offsets[-1])} recorded steps")
    header = {"format_version": IDENTIFIED_FORMAT_VERSION, **(meta or {})}
    path = identified_path(run_dir, label)
    atomic_savez(
        path, {IDENTIFIED_KEY: flags, "step_offsets": offsets, "meta": np.array(json.dumps(header))}
    )
    return path


def load_identified(
    run_dir: str | os.PathLike, label: str, step_offsets: np.ndarray
) -> np.ndarray | None:
    """The side file's flags, None if there is none; an error if it does not belong to the step
    records (another number of trials or steps) or has another format version."""
    path = identified_path(run_dir, label)
    if not path.is_file():
        return None
    d = load_npz(path)
    try:
        header = json.loads(str(d["meta"]))
        if header.get("format_version") != IDENTIFIED_FORMAT_VERSION:
            raise ValueError(f"format version {header.get('format_version')!r}")
        flags, offsets = d[IDENTIFIED_KEY], d["step_offsets"]
    except (KeyError, AttributeError, json.JSONDecodeError) as e:
        why = f"{type(e).__name__}: {e}"
        raise ValueError(f"{path}: not an identified-flags file ({why})") from None
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    if not np.array_equal(offsets, step_offsets) or flags.shape != (int(offsets[-1]),):
        raise ValueError(f"{path}: its flags do not belong to this run's step records")
    return flags.astype(np.int8)


def with_identified(run_dir: str | os.PathLike, label: str, steps: dict) -> dict:
    """`steps` with the side file's `identified` flags where the records lack them."""
    if IDENTIFIED_KEY not in steps:
        flags = load_identified(run_dir, label, steps["step_offsets"])
        if flags is not None:
            steps[IDENTIFIED_KEY] = flags
    return steps
