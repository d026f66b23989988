"""Where a result came from: the code's commit, the command, the library versions.

Every result file carries `provenance(base)` under the key "provenance", and every path it
records is relative to `base` (the folder of the run or of the result), so a result names no
machine's absolute paths and can be moved with its folder. `portable_path` makes a path
relative for storing; `resolve_path` turns a stored one (relative, or absolute as older files
hold) back into a usable path.

Nothing here imports the rest of ssrl, MuJoCo or numpy: versions are read from the installed
packages' metadata, and git is asked only for the checkout this package is imported from.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from collections.abc import Iterable, Mapping, Sequence
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

PROVENANCE_KEY = "provenance"
_PACKAGES = ("ssrl", "numpy", "mujoco", "dm-control", "scipy")
_REPO = Path(__file__).resolve().parent.parent


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(
            ["git", "-C", str(_REPO), *args],
            capture_output=True,
            text=True,
            timeout=20,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def code_commit() -> tuple[str | None, bool | None]:
    """(commit, dirty) of the checkout ssrl runs from; (None, None) outside a git checkout.

    Dirty means a tracked file differs from the commit (untracked files are not counted: run
    folders and caches live beside the code), result files apart (`dirty_status`)."""
    top = _git("rev-parse", "--show-toplevel")
    # Only a checkout of this project counts: an installed ssrl's folder (site-packages) may
    # sit inside someone else's repository (a .venv in a project), whose commit is not ours.
    if top is None or Path(top).resolve() != _REPO:
        return None, None
    commit = _git("rev-parse", "HEAD")
    if commit is None:
        return None, None
    status = _git("status", "--porcelain", "--untracked-files=no")
    return commit, None if status is None else dirty_status(status)


# Committed results the commands themselves rewrite: a re-run that writes its file into
# docs/results/ (as the documented commands do) changes data, not the code that ran, and must
# not mark the runs after it as made by other code.
RESULT_FOLDERS = ("docs/results/", "docs/figures/")


def dirty_status(porcelain: str) -> bool:
    """Whether `git status --porcelain` output names a changed tracked file outside the
    committed results (`RESULT_FOLDERS`); a rename counts by both its names."""
    for line in porcelain.splitlines():
        paths = line[3:].split(" -> ")
        if any(not p.strip('"').startswith(RESULT_FOLDERS) for p in paths):
            return True
    return False


@lru_cache(maxsize=1)
def versions() -> dict[str, str | None]:
    """Python's and the key packages' versions (None for one not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def portable_path(path: str | os.PathLike, base: str | os.PathLike) -> str:
    """`path` relative to `base` (both resolved first; '..' where it lies outside), in POSIX
    form, for storing in a file kept under `base`."""
    p = Path(path).expanduser().resolve()
    b = Path(base).expanduser().resolve()
    return Path(os.path.relpath(p, b)).as_posix()


def resolve_path(stored: str | os.PathLike, base: str | os.PathLike) -> Path:
    """A path read from a file under `base`: a relative one is relative to `base`; an absolute
    one (older files) is returned as it is."""
    p = Path(stored).expanduser()
    return p if p.is_absolute() else Path(os.path.normpath(Path(base) / p))


def _looks_absolute(text: str) -> bool:
    return text.startswith(os.sep) or text.startswith("~") or Path(text).is_absolute()


def portable_argv(argv: Sequence[str], base: str | os.PathLike) -> list[str]:
    """The command line with every absolute path (a whole argument or the value of
    `--opt=PATH`) made relative to `base`, and the program by its name only: `ssrl` also
    where it ran as `python -m ssrl.cli`, so the command reads as the one to type."""
    out = []
    for i, arg in enumerate(argv):
        if i == 0:
            name = Path(arg).name
            out.append("ssrl" if Path(arg).parts[-2:] == ("ssrl", "cli.py") else name)
            continue
        head, sep, value = arg.partition("=") if arg.startswith("-") else ("", "", arg)
        if value and _looks_absolute(value):
            value = portable_path(value, base)
        out.append(f"{head}{sep}{value}")
    return out


def provenance(base: str | os.PathLike | None = None, argv: Sequence[str] | None = None) -> dict:
    """What made a result: commit, dirty flag, package version, the command line (its absolute
    paths made relative to `base`, the folder of the file that records it; default the current
    folder) and the library versions."""
    base = Path.cwd() if base is None else Path(base)
    commit, dirty = code_commit()
    v = versions()
    return {
        "commit": commit,
        "dirty": dirty,
        "version": v["ssrl"],
        "argv": portable_argv(list(sys.argv if argv is None else argv), base),
        "versions": {k: val for k, val in v.items() if k != "ssrl"},
    }


def _set_portable(data: dict, dotted: str, base: Path) -> None:
    *parents, key = dotted.split(".")
    node: Any = data
    for part in parents:
        node = node.get(part) if isinstance(node, Mapping) else None
    if isinstance(node, dict) and isinstance(node.get(key), str | os.PathLike):
        node[key] = portable_path(node[key], base)


def stamp(
    result: dict,
    base: str | os.PathLike,
    paths: Iterable[str] = (),
    run_folder: bool = False,
    argv: Sequence[str] | None = None,
) -> dict:
    """Adds `provenance(base)` to `result` and stores each of `paths` (dotted keys, e.g.
    "config.exp1_sweep"; absent or null ones are left alone) relative to `base`. With
    `run_folder`, `base` is a run folder and the commits that stepped its trials (its
    config.json's `commits`, empty for a run made before they were recorded) are added as
    `run_commits`: a summary re-made by newer code then still names the code of its data.
    Returns `result` (changed in place)."""
    base = Path(base)
    for dotted in paths:
        _set_portable(result, dotted, base)
    result[PROVENANCE_KEY] = provenance(base, argv)
    if run_folder:
        result[PROVENANCE_KEY]["run_commits"] = run_commits(base)
    return result


def run_commits(run_dir: str | os.PathLike) -> list[str]:
    """The commits recorded in a run folder's config.json (in the order they first ran it)."""
    import json

    try:
        data = json.loads((Path(run_dir) / "config.json").read_text())
    except (OSError, ValueError):
        return []
    commits = data.get("commits") if isinstance(data, Mapping) else None
    return [str(c) for c in commits] if isinstance(commits, list) else []


def add_commit(commits: Sequence[str] | None) -> list[str]:
    """`commits` (a run's list so far) with this code's commit appended if new; a run that is
    resumed by other code then lists both."""
    out = [str(c) for c in commits or []]
    commit, dirty = code_commit()
    if commit is not None:
        c = commit + ("+dirty" if dirty else "")
        if c not in out:
            out.append(c)
    return out


def seed_commits(summaries: Mapping[Any, Mapping]) -> dict[str, dict]:
    """Per seed of a sweep: the commit of its summary and the commits of its run's trials."""
    out = {}
    for seed, summary in summaries.items():
        p = summary.get(PROVENANCE_KEY) if isinstance(summary, Mapping) else None
        out[str(seed)] = {
            "summary": commit_of(summary),
            "run": list(p.get("run_commits", [])) if isinstance(p, Mapping) else [],
        }
    return out


def commits_behind(result: Mapping) -> list[str]:
    """Every commit a loaded result file names, its own first: for a sweep also each seed's
    summary and run commits, and for merged sweeps every part's. Empty for a file made before
    provenance was recorded."""
    p = result.get(PROVENANCE_KEY) if isinstance(result, Mapping) else None
    out: list[str] = []

    def add(c: Any) -> None:
        if c and str(c) not in out:
            out.append(str(c))

    add(commit_of(result))
    if isinstance(p, Mapping):
        for c in p.get("run_commits", []):
            add(c)
        for entry in (p.get("seeds") or {}).values():
            add(entry.get("summary"))
            for c in entry.get("run", []):
                add(c)
        for part in p.get("merged_from", []):  # sweeps read as one (report.merge_sweeps)
            for c in commits_behind({PROVENANCE_KEY: part}):
                add(c)
    return out


def commit_of(result: Mapping) -> str | None:
    """The commit a loaded result names (None if it predates provenance); a dirty tree is
    marked with a trailing '+dirty'."""
    p = result.get(PROVENANCE_KEY) if isinstance(result, Mapping) else None
    if not isinstance(p, Mapping) or not p.get("commit"):
        return None
    return str(p["commit"]) + ("+dirty" if p.get("dirty") else "")
