"""The installed package lands under `ssrl` alone, and imports beside a user's own `models/`
and `tasks/` folders (common in ML projects) without shadowing them or being shadowed."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)],
        check=True,
    )
    (found,) = out.glob("ssrl-*.whl")
    return found


@pytest.mark.install
def test_the_wheel_puts_nothing_generic_at_the_top_of_site_packages(wheel):
    tops = {name.split("/")[0] for name in zipfile.ZipFile(wheel).namelist()}
    assert tops == {"ssrl", next(t for t in tops if t.endswith(".dist-info"))}
    names = zipfile.ZipFile(wheel).namelist()
    assert "ssrl/tasks/truck.py" in names and "ssrl/models/truck.xml" in names


@pytest.mark.install
def test_the_installed_task_imports_beside_a_users_models_and_tasks(wheel, tmp_path):
    site = tmp_path / "site"
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps"]
    subprocess.run([*pip, "--target", str(site), str(wheel)], check=True)
    user = tmp_path / "project"
    for pkg in ("models", "tasks"):
        (user / pkg).mkdir(parents=True)
        (user / pkg / "__init__.py").write_text(f"OWNER = 'user {pkg}'\n")
    code = (
        "import models, tasks\n"
        "from ssrl.tasks import truck\n"
        "import ssrl\n"
        "truck.load('push').reset()\n"
        "assert models.OWNER == 'user models' and tasks.OWNER == 'user tasks'\n"
        f"assert ssrl.__file__.startswith({str(site)!r}), ssrl.__file__\n"
        "print('ok')\n"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=user, env=env, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"


@pytest.mark.parametrize("folder", ["ssrl", "tasks", "models"])
def test_pyproject_lists_every_package_of_the_repository(folder):
    """pyproject names its packages one by one (tasks/ and models/ install under ssrl): each
    folder with an __init__.py must be there, or the wheel silently lacks it."""
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    prefix = {"ssrl": "ssrl", "tasks": "ssrl.tasks", "models": "ssrl.models"}[folder]
    for init in (ROOT / folder).rglob("__init__.py"):
        parts = init.parent.relative_to(ROOT / folder).parts
        package = ".".join((prefix, *parts))
        assert package in listed, f"{package} ({init.parent}) is not in pyproject's packages"
