"""Every module of the package imports on its own, whatever was imported before it: no import cycle."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import REPO

SCRIPT = r"""
import importlib, importlib.util, pkgutil, sys
import uavbls
# modules of an optional dependency, imported only where it is installed
OPTIONAL = {"uavbls.envs.benchmarl_task": "benchmarl"}
names = sorted(m.name for m in pkgutil.walk_packages(uavbls.__path__, "uavbls."))
names = [n for n in names if n not in OPTIONAL or importlib.util.find_spec(OPTIONAL[n]) is not None]
failed = []
for order in (names, names[::-1]):
    for name in order:
        for loaded in [m for m in sys.modules if m == "uavbls" or m.startswith("uavbls.")]:
            del sys.modules[loaded]  # a fresh package each time: the module is imported first
        try:
            importlib.import_module(name)
        except Exception as error:
            failed.append(f"{name}: {type(error).__name__}: {error}")
print(len(names))
print("\n".join(failed))
sys.exit(1 if failed else 0)
"""


@pytest.mark.slow
def test_every_module_imports_alone_in_any_order():
    result = subprocess.run([sys.executable, "-c", SCRIPT], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr[-2000:]
    assert int(result.stdout.split()[0]) >= 20
