"""The package as a user installs it: a wheel built from the sources, installed outside the
clone, trains and evaluates from another folder through its console scripts."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from conftest import REPO, tiny_overrides

SOURCES = ("pyproject.toml", "README.md", "uavbls", "conf")


def run(args: list[str], cwd: Path, env: dict[str, str] | None = None, timeout: float = 300):
    result = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, f"{' '.join(args[:4])} …\n{result.stdout[-1500:]}\n{result.stderr[-3000:]}"
    return result


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """The wheel built from a copy of the sources (the clone stays untouched) and installed,
    without dependencies and without the network, into a folder of its own: the test
    environment already holds every dependency, so nothing is downloaded twice."""
    root = tmp_path_factory.mktemp("package")
    source = root / "source"
    source.mkdir()
    for name in SOURCES:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(path, source / name)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(root / "dist"), str(source)], root)
    (wheel,) = (root / "dist").glob("uavbls-*.whl")
    site = root / "site"
    run([*pip, "install", "--no-deps", "--no-index", "--target", str(site), str(wheel)], root)
    env = {**os.environ, "PYTHONPATH": str(site)}
    return site, env


@pytest.mark.slow
def test_the_wheel_ships_every_config_of_the_clone(installed):
    site, _ = installed
    (wheel,) = (site.parent / "dist").glob("uavbls-*.whl")
    shipped = {name for name in zipfile.ZipFile(wheel).namelist() if name.endswith(".yaml")}
    in_clone = {f"uavbls/conf/{path.relative_to(REPO / 'conf')}" for path in (REPO / "conf").rglob("*.yaml")}
    assert in_clone and shipped == in_clone


@pytest.mark.slow
def test_the_installed_wheel_trains_and_evaluates_from_another_folder(installed, tmp_path):
    site, env = installed
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = run([sys.executable, "-c", "import uavbls, uavbls.conf; print(uavbls.__file__)"], elsewhere, env)
    assert Path(where.stdout.strip()).is_relative_to(site)  # the wheel's copy, not the clone's
    run_dir = tmp_path / "run"
    tiny = [*tiny_overrides("sac"), "train.total_frames=64", "train.eval_every_frames=64", "train.plots=false"]
    run([str(site / "bin" / "uavbls-train"), *tiny, f"hydra.run.dir={run_dir}"], elsewhere, env)
    summary = json.loads((run_dir / "eval_summary.json").read_text())
    assert summary["frames"] == 64 and summary["algo"] == "sac"
    run([str(site / "bin" / "uavbls-evaluate"), f"run_dir={run_dir}"], elsewhere, env)
    assert any((run_dir / "evaluation").iterdir())
    assert not (elsewhere / "outputs").exists() and not any(elsewhere.iterdir())
