"""The README's two commands and CI stay in step."""

from __future__ import annotations

import re

from conftest import REPO


def readme_commands() -> list[str]:
    text = (REPO / "README.md").read_text()
    return re.findall(r"```bash\n(.+?)\n```", text)[:2]


def test_readme_opens_with_the_main_and_the_test_command():
    main, tests = readme_commands()
    assert main.endswith("python -m uavbls.train")
    assert "pytest" in tests and "python3 -m venv" in main and "python3 -m venv" in tests


def test_ci_runs_the_readme_test_command_and_fails_on_no_tests():
    ci = (REPO / ".ci" / "run").read_text()
    _, tests = readme_commands()
    assert tests in ci.splitlines()
    assert '"$rc" -eq 5' in ci
