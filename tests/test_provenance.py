"""Provenance: every result names its code, and no committed file holds a machine's paths."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from ssrl import provenance as prov

ROOT = Path(__file__).resolve().parents[1]

# A path that names one machine's folders (a user's home, a scratch or work area); system
# programs such as /usr/bin/time are the same everywhere and are not flagged.
MACHINE_PATH = re.compile(
    rb"(?:^|[\s\"'(=:`,\[])(/(?:work|home|tmp|Users|root|mnt|srv|private|opt|var|scratch)/"
    rb"[^\s\"'`)]*|[A-Za-z]:\\\\[^\s\"]*)"
)


def _committed_files() -> list[Path]:
    try:
        out = subprocess.run(
            ["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=True
        ).stdout
        names = [n for n in out.decode().split("\0") if n]
    except (OSError, subprocess.CalledProcessError):  # a copy without git: every file there
        names = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*") if p.is_file()]
    return [
        ROOT / n for n in names if n.startswith("docs/") or n.endswith(".json") or n.endswith(".md")
    ]


def test_the_pattern_finds_absolute_paths_and_spares_relative_ones():
    assert MACHINE_PATH.search(b'"from": "/work/runs/sw1/seed0"')
    assert MACHINE_PATH.search(b"see /home/me/runs")
    assert not MACHINE_PATH.search(b'"from": "../runs/sw1/seed0"')
    assert not MACHINE_PATH.search(b"`/usr/bin/time -v ssrl exp1`")
    assert not MACHINE_PATH.search(b"docs/results/ident-compare/seed-0.json")


def test_no_committed_file_under_docs_nor_any_json_or_md_holds_an_absolute_path():
    files = [p for p in _committed_files() if p.exists()]
    assert files, "no committed files found"
    found = []
    for path in files:
        for m in MACHINE_PATH.finditer(path.read_bytes()):
            found.append(f"{path.relative_to(ROOT)}: {m.group(1)[:80].decode(errors='replace')}")
    assert not found, "absolute paths in committed files:\n" + "\n".join(found[:20])


def test_portable_path_is_relative_and_resolves_back(tmp_path):
    run = tmp_path / "runs" / "exp2"
    exp1 = tmp_path / "runs" / "exp1-seed0"
    stored = prov.portable_path(exp1, run)
    assert stored == "../exp1-seed0"
    assert prov.resolve_path(stored, run).resolve() == exp1.resolve()
    # An absolute path from an older file is kept as it is.
    assert prov.resolve_path(str(exp1), run) == exp1


def test_argv_loses_absolute_paths_and_the_program_folder(tmp_path):
    argv = [
        "/some/venv/bin/ssrl",
        "exp2",
        "--from",
        str(tmp_path / "a"),
        f"--out={tmp_path / 'b'}",
        "--seed",
        "3",
    ]
    got = prov.portable_argv(argv, tmp_path)
    assert got == ["ssrl", "exp2", "--from", "a", "--out=b", "--seed", "3"]
    # `python -m ssrl.cli ...` is the same command.
    module = prov.portable_argv([str(tmp_path / "ssrl" / "cli.py"), *argv[1:]], tmp_path)
    assert module == got
    assert prov.portable_argv(["/x/other/cli.py"], tmp_path) == ["cli.py"]


def test_provenance_names_this_checkout_and_the_versions(tmp_path):
    p = prov.provenance(tmp_path, argv=["ssrl", "report", str(tmp_path / "x")])
    assert p["argv"] == ["ssrl", "report", "x"]
    assert p["version"] and p["versions"]["python"] == ".".join(map(str, sys.version_info[:3]))
    assert {"numpy", "mujoco"} <= set(p["versions"])
    head = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True
    )
    # The commit is the checkout's when ssrl runs from it (an installed copy has none).
    from_checkout = Path(prov.__file__).resolve().parents[1] == ROOT.resolve()
    if head.returncode == 0 and from_checkout:
        assert p["commit"] == head.stdout.strip()
        assert isinstance(p["dirty"], bool)
    assert not MACHINE_PATH.search(json.dumps(p).encode())


def test_stamp_makes_named_paths_relative_and_reads_the_run_commits(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"commits": ["aaa", "bbb+dirty"]}))
    result = {"from": str(tmp_path / "runs" / "s0"), "config": {"exp1_sweep": str(tmp_path)}}
    prov.stamp(result, tmp_path, paths=("from", "config.exp1_sweep", "absent.key"), run_folder=True)
    assert result["from"] == "runs/s0" and result["config"]["exp1_sweep"] == "."
    assert result["provenance"]["run_commits"] == ["aaa", "bbb+dirty"]
    # Its own commit first where it has one (none for an installed copy), then the run's.
    assert prov.commits_behind(result)[-2:] == ["aaa", "bbb+dirty"]


def test_add_commit_appends_only_a_new_commit(monkeypatch):
    monkeypatch.setattr(prov, "code_commit", lambda: ("c2", False))
    assert prov.add_commit(["c1"]) == ["c1", "c2"]
    assert prov.add_commit(["c1", "c2"]) == ["c1", "c2"]
    monkeypatch.setattr(prov, "code_commit", lambda: ("c2", True))
    assert prov.add_commit(["c1", "c2"]) == ["c1", "c2", "c2+dirty"]
    monkeypatch.setattr(prov, "code_commit", lambda: (None, None))
    assert prov.add_commit(None) == []


def test_the_report_names_one_commit_or_marks_a_mix():
    from ssrl.experiments.report import code_line

    one = {"provenance": {"commit": "a" * 40, "dirty": False, "run_commits": ["a" * 40]}}
    assert code_line([one]) == "Code: commit aaaaaaa."
    mixed = {
        "provenance": {
            "commit": "a" * 40,
            "seeds": {"0": {"summary": "a" * 40, "run": ["b" * 40]}},
        }
    }
    assert code_line([mixed]) == "Code: MIXED commits aaaaaaa, bbbbbbb."
    assert code_line([{}]) == ""  # a file from before provenance: its table as it was
    # A file from before commits were recorded says so, and what its own record says of the
    # detection rule it was made under.
    legacy = {"provenance": {"commit": None, "legacy": "made then", "committed_in": "c" * 40}}
    assert (
        code_line([legacy]) == "Code: not recorded (made before result files recorded it; "
        "committed in ccccccc)."
    )
    old = {
        "provenance": {
            "commit": None,
            "legacy": "under the rule before ssrl.experiments.detection: the first single step",
        }
    }
    line = code_line([old])
    assert line.startswith("Code: not recorded (made before result files recorded it).")
    assert "Detection under the earlier rule" in line and "not the one rule" in line


@pytest.mark.skipif(os.name != "posix", reason="POSIX paths")
def test_an_exp2_config_stores_from_dir_relative_and_loads_it_resolved(tmp_path):
    from ssrl.config import to_dict
    from ssrl.experiments.exp2 import EXP2, Exp2Config, load_config

    run = tmp_path / "exp2"
    run.mkdir()
    exp1 = tmp_path / "exp1"
    data = EXP2.stored(to_dict(Exp2Config(from_dir=str(exp1))), run)
    assert data["from_dir"] == "../exp1"
    (run / "config.json").write_text(
        json.dumps({"experiment": "exp2", "format_version": 2, "config": data})
    )
    assert Path(load_config(run).from_dir).resolve() == exp1.resolve()
    # An older folder's absolute from_dir still loads, and stores as the same relative path.
    data_abs = {**data, "from_dir": str(exp1)}
    (run / "config.json").write_text(
        json.dumps({"experiment": "exp2", "format_version": 2, "config": data_abs})
    )
    assert Path(load_config(run).from_dir) == exp1
    assert EXP2.stored(data_abs, run) == data


def test_an_installed_copy_inside_another_repository_records_no_commit(tmp_path, monkeypatch):
    """ssrl installed in a .venv inside a user's own repository must not record that
    repository's commit as its code's."""
    if subprocess.run(["git", "--version"], capture_output=True).returncode != 0:
        pytest.skip("no git")
    repo = tmp_path / "project"
    site = repo / ".venv" / "site-packages"
    site.mkdir(parents=True)
    subprocess.run(["git", "init", "-q", str(repo)], check=True)
    subprocess.run(
        ["git", "-C", str(repo), "-c", "user.name=u", "-c", "user.email=u@x", "commit", "-q",
         "--allow-empty", "-m", "theirs"],
        check=True,
    )  # fmt: skip
    monkeypatch.setattr(prov, "_REPO", site.resolve())
    assert prov.code_commit() == (None, None)


def test_a_rewritten_result_file_leaves_the_code_clean_and_any_other_change_does_not():
    """The documented commands write into docs/results/: that is data, not the code that ran."""
    assert not prov.dirty_status("")
    assert not prov.dirty_status(" M docs/results/ident-compare/seed-0.json\n")
    assert not prov.dirty_status(" M docs/figures/exp1_switching.png")
    assert prov.dirty_status(" M ssrl/provenance.py")
    assert prov.dirty_status(" M docs/results/a.json\nM  tasks/truck.py\n")
    assert prov.dirty_status(" M docs/experiment1.md")  # the docs' prose is not a result
    assert prov.dirty_status("R  docs/results/a.json -> ssrl/a.py")
    assert prov.dirty_status("R  ssrl/a.py -> docs/results/a.json")
