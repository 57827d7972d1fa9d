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


def test_ci_and_the_readme_install_from_the_committed_constraints():
    """Every dependency of the package and of its test extra is pinned to one exact version, so
    a release elsewhere cannot break main; the ranges in pyproject.toml stay ranges for users."""
    import tomllib

    _, tests = readme_commands()
    assert "-c .ci/constraints.txt" in tests
    pins = {}
    for line in (REPO / ".ci" / "constraints.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            name, _, version = line.partition("==")
            assert version and re.fullmatch(r"[\w.+!-]+", version), f"not an exact pin: {line!r}"
            pins[re.sub(r"[-_.]+", "-", name).lower()] = version
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]

    def names(requirements: list[str]) -> set[str]:
        out = set()
        for requirement in requirements:
            name = re.match(r"[A-Za-z0-9_.-]+", requirement).group(0)
            if name == "uavbls":  # uavbls[sweep,...]: the extras it names
                out |= names([r for extra in re.findall(r"\w+", requirement.split("[", 1)[1]) for r in extras[extra]])
            else:
                out.add(re.sub(r"[-_.]+", "-", name).lower())
        return out

    needed = names(project["dependencies"]) | names(extras["test"])
    assert needed - set(pins) == set(), f"not pinned in .ci/constraints.txt: {sorted(needed - set(pins))}"
    assert pins["torch"].startswith("2.14."), "torchrl 0.14's extension needs torch 2.14"
    assert any(">" in r or ("==" in r and "*" in r) for r in project["dependencies"]), "the package keeps ranges"


def test_the_newest_dependencies_check_is_documented_and_refreshes_the_constraints():
    script = (REPO / ".ci" / "newest-deps").read_text()
    assert 'pip" install -q -e ".[test]"' in script and "-c" not in script.split('pip" install', 1)[1].split("\n")[0]
    assert '-m "not slow"' in script and "freeze --all --exclude uavbls" in script and "> .ci/constraints.txt" in script
    usage = (REPO / "docs" / "usage.md").read_text()
    assert "bash .ci/newest-deps" in usage and "bash .ci/newest-deps --write" in usage


def test_the_package_list_names_every_subpackage():
    """pyproject.toml lists the packages by hand (conf/ ships as uavbls.conf through a
    package-dir mapping, which find cannot see): a new subpackage must join the list."""
    import tomllib

    setuptools = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    on_disk = {".".join(path.parent.relative_to(REPO).parts) for path in (REPO / "uavbls").rglob("__init__.py")} | {
        "uavbls.conf"
    }
    assert set(setuptools["packages"]) == on_disk
    assert setuptools["package-dir"] == {"uavbls.conf": "conf"} and (REPO / "conf" / "__init__.py").exists()
