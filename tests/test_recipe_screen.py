"""experiments.recipe_screen's CLI (conf/recipe_screen): bad arguments refused in one line naming
the field, and a screen whose runs have all finished (no training) writing the record it always
has: its keys, its run folders <candidate>_s<seed>, and the candidates of earlier calls kept."""

from __future__ import annotations

import json
import sys

import pytest
from conftest import REPO, run_cli
from uavbls.conf import CONF_DIR

from uavbls.config.compose import compose_config

sys.path.insert(0, str(REPO))
from experiments import recipe_screen


def composed(overrides: list[str]):
    """The config ``python -m experiments.recipe_screen <overrides>`` runs, for ``main``."""
    return compose_config(CONF_DIR / "recipe_screen", "recipe_screen", overrides)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["candidates=[baseline,nope]"], r"candidates=\['baseline', 'nope'\] is invalid: must be names of CANDIDATES"),
        (["candidates=[]"], r"candidates=\[\] is invalid: must name one"),
        (["episodes=-1"], r"episodes=-1 is invalid: must be an integer >= 1"),
        (["frames=0"], r"frames=0 is invalid: must be an integer >= 1"),
        (["jobs=0"], r"jobs=0 is invalid: must be an integer >= 1"),
        (["seeds=[]"], r"seeds=\[\] is invalid: must name at least one seed"),
        (["seeds=[0,-1]"], r"seeds=\[0, -1\] is invalid: must be integers >= 0"),
    ],
)
def test_bad_arguments_are_refused_in_one_line_naming_the_field(tmp_path, overrides, message):
    args = [*overrides, f"work_dir={tmp_path / 'work'}", f"out={tmp_path / 'out.json'}"]
    with pytest.raises(SystemExit, match=f"^recipe_screen: {message}"):
        recipe_screen.main(composed(args))
    assert not (tmp_path / "work").exists() and not (tmp_path / "out.json").exists()


def test_the_cli_refuses_an_unknown_candidate_without_a_traceback(tmp_path):
    done = run_cli("experiments.recipe_screen", ["candidates=[nope]", f"work_dir={tmp_path}"], cwd=REPO)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr[-2000:]
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("recipe_screen: candidates=['nope'] is invalid: must be names of CANDIDATES (baseline,")
    assert last.endswith("which 'nope' is not")


def finished(work, name: str, seed: int, reward: float) -> None:
    """A finished run folder as uavbls.train leaves it (its eval_summary.json)."""
    run_dir = work / "runs" / f"{name}_s{seed}"
    run_dir.mkdir(parents=True)
    tour = {"eval/episode_reward": 250.0}
    summary = {
        "metrics": {"eval/episode_reward": reward},
        "reference_policies": {"tour": tour, "greedy_full": {"eval/episode_reward": 200.0}},
        "frames": 1024,
        "updates": 8,
        "wall_time_s": 1.5,
    }
    (run_dir / "eval_summary.json").write_text(json.dumps(summary))


def test_finished_runs_are_summarised_into_the_record_and_earlier_candidates_stay(tmp_path, monkeypatch):
    work, out = tmp_path / "work", tmp_path / "out.json"
    for seed, reward in ((0, 260.0), (1, 240.0)):
        finished(work, "baseline", seed, reward)
        finished(work, "small_batch", seed, reward + 50.0)
    monkeypatch.setattr(recipe_screen, "launch", lambda *args, **kwargs: pytest.fail("every run had finished"))
    common = [f"work_dir={work}", f"out={out}", "frames=1024", "episodes=2"]
    recipe_screen.main(composed(["candidates=[baseline]", *common]))
    record = json.loads(out.read_text())
    assert list(record) == ["about", "command", "frames", "episodes", "tuning_offset", "machine", "candidates"]
    assert record["about"] == "Screen training recipes on tuning episodes that no reported number uses:"
    assert (record["frames"], record["episodes"], record["tuning_offset"]) == (1024, 2, recipe_screen.TUNING_OFFSET)
    baseline = record["candidates"]["baseline"]
    assert baseline["seeds"] == [0, 1] and baseline["runs"]["0"]["reward"] == 260.0
    assert (baseline["mean_reward"], baseline["mean_over_tour"], baseline["seeds_above_tour"]) == (250.0, 0.0, 1)
    # a second call screens another candidate: the first stays in the record
    recipe_screen.main(composed(["candidates=[small_batch]", *common]))
    record = json.loads(out.read_text())
    assert list(record["candidates"]) == ["baseline", "small_batch"]
    assert record["candidates"]["small_batch"]["overrides"] == recipe_screen.CANDIDATES["small_batch"]
    # at another budget the earlier candidates are not comparable: the record starts again
    recipe_screen.main(composed(["candidates=[small_batch]", *common[:2], "frames=1024", "episodes=3"]))
    assert list(json.loads(out.read_text())["candidates"]) == ["small_batch"]
