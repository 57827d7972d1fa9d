"""The package as a user installs it: a wheel built from the sources, installed outside the
clone, trains and evaluates from another folder through its console scripts."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from conftest import REPO, tiny_overrides

SOURCES = ("pyproject.toml", "README.md", "uavbls", "conf")


def run(args: list[str], cwd: Path, timeout: float = 300):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    result = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, f"{' '.join(args[:4])} …\n{result.stdout[-1500:]}\n{result.stderr[-3000:]}"
    return result


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path]:
    """The wheel built from a copy of the sources (the clone stays untouched), installed without
    the network into a virtual environment of its own. That environment sees the test
    environment's dependencies through a path file (nothing is downloaded twice), but not its
    editable install of uavbls, whose import hook would otherwise fill any gap of the wheel from
    the clone. Returns (the wheel, the environment's python)."""
    root = tmp_path_factory.mktemp("package")
    source = root / "source"
    source.mkdir()
    for name in SOURCES:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(path, source / name)
    pip = ["-m", "pip", "--disable-pip-version-check", "-q"]
    run(
        [sys.executable, *pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", "dist", str(source)],
        root,
    )
    (wheel,) = (root / "dist").glob("uavbls-*.whl")
    venv = root / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", str(venv)], root)
    python = venv / "bin" / "python"
    own = run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], root).stdout.strip()
    # A path line adds the test environment's packages; the .pth files there are not run.
    Path(own, "test_environment.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    run([str(python), *pip, "install", "--no-deps", "--no-index", str(wheel)], root)
    return wheel, python


@pytest.mark.slow
def test_the_wheel_ships_every_module_and_config_of_the_clone(installed):
    wheel, _ = installed
    shipped = set(zipfile.ZipFile(wheel).namelist())
    modules = {str(path.relative_to(REPO)) for path in (REPO / "uavbls").rglob("*.py")}
    configs = {f"uavbls/conf/{path.relative_to(REPO / 'conf')}" for path in (REPO / "conf").rglob("*.yaml")}
    assert modules and configs and "uavbls/conf/__init__.py" in shipped
    assert modules - shipped == set() and configs - shipped == set()


@pytest.mark.slow
def test_the_installed_wheel_trains_and_evaluates_from_another_folder(installed, tmp_path):
    _, python = installed
    venv = python.parent.parent
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    probe = (
        "import uavbls, uavbls.algos, uavbls.envs, uavbls.models, uavbls.conf as c; print(uavbls.__file__, c.CONF_DIR)"
    )
    where = run([str(python), "-c", probe], elsewhere).stdout.split()
    assert all(Path(path).is_relative_to(venv) for path in where), where  # the wheel's copy, not the clone's
    run_dir = tmp_path / "run"
    tiny = [*tiny_overrides("sac"), "train.total_frames=64", "train.eval_every_frames=64", "train.plots=false"]
    run([str(venv / "bin" / "uavbls-train"), *tiny, f"hydra.run.dir={run_dir}"], elsewhere)
    summary = json.loads((run_dir / "eval_summary.json").read_text())
    assert summary["frames"] == 64 and summary["algo"] == "sac"
    run([str(venv / "bin" / "uavbls-evaluate"), f"run_dir={run_dir}"], elsewhere)
    assert any((run_dir / "evaluation").iterdir())
    assert not any(elsewhere.iterdir())  # nothing written where it was started


COMPOSE_EVERY_CONFIG = r"""
import json
from pathlib import Path

from uavbls.conf import CONF_DIR
from uavbls.config.compose import compose_config, compose_train_config
from uavbls.config.schemas import register_configs
from uavbls.study.golden import read_golden
from uavbls.study.plan import compose_fig2

register_configs()
composed = []
groups = {
    group: sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))
    for group in ("algo", "regime", "replay", "logger", "model", "env")
}
for group, options in groups.items():
    for option in options:
        compose_train_config([f"{group}={option}"])
        composed.append(f"{group}={option}")
for name in ("evaluate", "study_job", "launch_job"):
    compose_config(CONF_DIR, name, [])
    composed.append(name)
for folder, name in (
    ("transfer", "transfer_study"),
    ("sb3_reference", "sb3_reference"),
    ("shortfall", "shortfall"),
    ("recipe_screen", "recipe_screen"),
):
    compose_config(CONF_DIR / folder, name, [])
    composed.append(name)
for profile in sorted(p.stem for p in (CONF_DIR / "fig2" / "profile").glob("*.yaml")):
    compose_fig2([f"profile={profile}"])
    composed.append(f"fig2 profile={profile}")
print(json.dumps({"composed": composed, "golden": sorted(read_golden()["learners"]), "conf": str(CONF_DIR)}))
"""


@pytest.mark.slow
def test_the_installed_wheel_composes_every_shipped_config_from_another_folder(installed, tmp_path):
    """The package stands alone: every config group option, the evaluate and job configs and
    every study profile compose from the wheel's own copy, and its golden fingerprints ship with it."""
    _, python = installed
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    answer = json.loads(run([str(python), "-c", COMPOSE_EVERY_CONFIG], elsewhere).stdout.strip().splitlines()[-1])
    assert Path(answer["conf"]).is_relative_to(python.parent.parent)  # the wheel's configs, not the clone's
    expected = {
        f"{g}={p.stem}"
        for g in ("algo", "regime", "replay", "logger", "model", "env")
        for p in (REPO / "conf" / g).glob("*.yaml")
    }
    expected |= {f"fig2 profile={p.stem}" for p in (REPO / "conf" / "fig2" / "profile").glob("*.yaml")}
    studies = {"transfer_study", "sb3_reference", "shortfall", "recipe_screen"}
    assert expected | {"evaluate", "study_job", "launch_job", *studies} == set(answer["composed"])
    assert answer["golden"] == sorted(json.loads((REPO / "uavbls" / "study" / "golden.json").read_text())["learners"])
    assert not any(elsewhere.iterdir())


def test_the_package_names_nothing_of_the_clone():
    """The package stands alone: no module of uavbls imports the clone's scripts or reads a path
    of them; a study's paths are config values (conf/fig2) and the golden file ships beside its code."""
    naming = [
        f"{path.relative_to(REPO)}:{number}"
        for path in (REPO / "uavbls").rglob("*.py")
        for number, line in enumerate(path.read_text().splitlines(), 1)
        if "experiments" in line
    ]
    assert naming == []
