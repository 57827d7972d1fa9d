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


def test_experiments_are_run_one_way_as_modules_from_the_repository_root():
    """Every documented experiment command is ``python -m experiments.<name>``, never a path."""
    sources = [REPO / "README.md", *(REPO / "docs").glob("*.md"), *(REPO / "experiments").glob("*.py")]
    by_path = [
        f"{source.name}: {match.group(0)}"
        for source in sources
        for match in re.finditer(r"python3? (?:\S+/)?experiments/\w+\.py", source.read_text())
    ]
    assert by_path == []
    modules = {path.stem for path in (REPO / "experiments").glob("*.py")}
    documented = {m for source in sources for m in re.findall(r"python3? -m experiments\.(\w+)", source.read_text())}
    assert documented <= modules, f"docs run experiments that do not exist: {documented - modules}"
