"""uavbls.study.launch: plain module calls spread by Hydra's launchers, each a fresh process, failures
named with their log; the study's runs go through the same multirun (tests/test_store.py)."""

from __future__ import annotations

import json
import os
import sys

import pytest

from uavbls.study.launch import launch, output_to, write_call_plan


def json_tool_jobs(tmp_path, documents: dict[str, str]) -> dict[str, dict]:
    """One ``python -m json.tool <in> <out>`` call per document: a module call with a visible result."""
    jobs = {}
    for name, text in documents.items():
        source = tmp_path / f"{name}.in"
        source.write_text(text)
        jobs[name] = {"module": "json.tool", "args": ["--sort-keys", str(source), str(tmp_path / f"{name}.out")]}
    return jobs


@pytest.mark.parametrize("launcher", ["joblib", "basic"])
def test_launch_runs_every_named_call_of_the_plan_and_only_those(tmp_path, launcher):
    documents = {"a": '{"z": 1, "y": [2, 3]}', "b": '{"k": "v"}', "skipped": "{}"}
    plan = write_call_plan(tmp_path / "plan.json", tmp_path / "work", json_tool_jobs(tmp_path, documents))
    launch(plan, ["a", "b"], launcher=launcher, jobs=2)
    for name in ("a", "b"):
        assert json.loads((tmp_path / f"{name}.out").read_text()) == json.loads(documents[name])
        log = (tmp_path / "work" / "logs" / f"{name}.log").read_text()
        assert log.startswith(f"$ python -m json.tool --sort-keys {tmp_path / name}.in")
    assert not (tmp_path / "skipped.out").exists()


def test_jobs_run_as_fresh_processes(tmp_path, monkeypatch):
    modules = tmp_path / "modules"
    modules.mkdir()
    (modules / "pid_writer.py").write_text("import os, sys\nopen(sys.argv[1], 'w').write(str(os.getpid()))\n")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(modules), os.environ.get("PYTHONPATH")])))
    jobs = {f"j{i}": {"module": "pid_writer", "args": [str(tmp_path / f"j{i}.pid")]} for i in range(3)}
    launch(write_call_plan(tmp_path / "plan.json", tmp_path / "work", jobs), list(jobs), launcher="joblib", jobs=1)
    pids = {(tmp_path / f"{name}.pid").read_text() for name in jobs}  # one lane reuses its joblib worker
    assert len(pids) == 3 and str(os.getpid()) not in pids


def test_a_failing_call_is_named_with_its_log_and_the_others_finish(tmp_path):
    documents = {"good": '{"a": 1}', "broken": "{not json"}
    plan = write_call_plan(tmp_path / "plan.json", tmp_path / "work", json_tool_jobs(tmp_path, documents))
    with pytest.raises(RuntimeError, match=r"python -m uavbls\.study\.launch failed") as failure:
        launch(plan, ["broken", "good"], launcher="basic")
    assert "json.tool failed" in str(failure.value) and "broken.log" in str(failure.value)  # the job and its log
    assert json.loads((tmp_path / "good.out").read_text()) == {"a": 1}
    assert "Expecting property name" in (tmp_path / "work" / "logs" / "broken.log").read_text()


def test_bad_plans_and_launchers_are_refused_before_anything_runs(tmp_path):
    with pytest.raises(ValueError, match="job 'x' needs a 'module'"):
        write_call_plan(tmp_path / "plan.json", tmp_path, {"x": {"args": []}})
    for name in ("a,b", "1.0", "null", "a=b", "a b"):  # each would be read as syntax or as a non-string
        with pytest.raises(ValueError, match=r"job name .* is invalid"):
            write_call_plan(tmp_path / "plan.json", tmp_path, {name: {"module": "json.tool", "args": []}})
    plan = write_call_plan(tmp_path / "plan.json", tmp_path, {"a": {"module": "json.tool", "args": []}})
    with pytest.raises(ValueError, match="launcher='pbs' is invalid"):
        launch(plan, ["a"], launcher="pbs")


def test_paths_with_override_syntax_reach_the_job_literally(tmp_path):
    folder = tmp_path / "runs,v=2 [x]"  # a comma, '=' and brackets: sweep and override syntax unquoted
    folder.mkdir()
    plan = write_call_plan(folder / "plan.json", folder / "work", json_tool_jobs(folder, {"a": '{"k": 1}'}))
    launch(plan, ["a"], launcher="basic")
    assert json.loads((folder / "a.out").read_text()) == {"k": 1}


def test_output_to_sends_both_streams_and_a_failure_to_the_log_then_restores_them(tmp_path, capfd):
    log = tmp_path / "logs" / "job.log"
    with output_to(log, "$ heading"):
        print("from print")
        os.write(2, b"from fd 2\n")  # what a C extension writes
    with pytest.raises(ValueError, match="inside"), output_to(log, "$ second"):
        print("before the failure", file=sys.stderr)
        raise ValueError("inside")
    print("after")
    text = log.read_text()
    assert text.startswith("$ heading\nfrom print\nfrom fd 2\n$ second\nbefore the failure\n")
    assert "Traceback" in text and "ValueError: inside" in text  # the failure, with its traceback
    out, err = capfd.readouterr()
    assert out == "after\n" and err == "", "the streams were not restored"
