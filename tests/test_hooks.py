"""The training loop's phases and hooks (uavbls.training.loop.Training, uavbls.training.hooks)."""

from __future__ import annotations

import pytest
from conftest import tiny_overrides

from uavbls.training.hooks import Stopwatch, TrainingHook
from uavbls.training.loggers import read_metrics

# tiny_overrides: 256 frames, in batches of 32 (PPO 64), evaluations and checkpoints every 128.
FRAMES, EVERY = 256, 128


class Recorder(TrainingHook):
    def __init__(self) -> None:
        self.calls: list[tuple[str, int]] = []

    def on_start(self, training):
        self.calls.append(("start", training.agent.frames))

    def on_collected(self, training, batch):
        assert "train/updates" not in training.last_eval
        self.calls.append(("collected", training.agent.frames + batch.numel()))  # frames once learned

    def on_learned(self, training, batch, metrics):
        assert (
            batch.numel() == training.config.algo.frames_per_batch
            and "train/updates" in metrics
            and "eval/episode_reward" not in metrics
        )
        self.calls.append(("learned", training.agent.frames))

    def on_evaluated(self, training, evaluation):
        assert "eval/episode_reward" in evaluation
        self.calls.append(("evaluated", training.agent.frames))

    def on_metrics(self, training, metrics):
        metrics["hook/frames_seen"] = float(training.agent.frames)  # a hook may add to what is logged
        self.calls.append(("metrics", training.agent.frames))

    def on_checkpoint(self, training, name):
        self.calls.append((f"checkpoint:{name}", training.agent.frames))

    def on_end(self, training):
        self.calls.append(("end", training.agent.frames))


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_hooks_see_every_phase_in_the_loops_order(compose_config, tmp_path, algo):
    from uavbls.training.loop import Training

    cfg = compose_config([*tiny_overrides(algo), "train.plots=false"])
    batch = cfg.algo.frames_per_batch
    recorder = Recorder()
    Training(cfg, tmp_path, hooks=[recorder]).run()
    calls = recorder.calls
    assert calls[0] == ("start", 0) and calls[-1] == ("end", FRAMES)
    expected_batches = list(range(batch, FRAMES + 1, batch))
    assert [f for phase, f in calls if phase == "collected"] == expected_batches
    assert [f for phase, f in calls if phase == "learned"] == expected_batches
    assert [f for phase, f in calls if phase == "metrics"] == expected_batches
    assert [f for phase, f in calls if phase == "evaluated"] == [EVERY, FRAMES]
    # within a batch: learned, then evaluated (when due), then metrics
    for frames in (EVERY, FRAMES):
        phases = [phase for phase, f in calls if f == frames and not phase.startswith("checkpoint")]
        assert phases[:4] == ["collected", "learned", "evaluated", "metrics"]
    assert ("checkpoint:latest", FRAMES) in calls  # the last checkpoint comes before on_end
    assert calls.index(("checkpoint:latest", FRAMES)) < calls.index(("end", FRAMES))
    logged = read_metrics(tmp_path)
    assert [row["step"] for row in logged] == expected_batches
    assert all(row["hook/frames_seen"] == row["step"] for row in logged)


def test_stopwatch_spans_the_batches_after_its_start(compose_config, tmp_path):
    from uavbls.training.loop import Training

    cfg = compose_config([*tiny_overrides("sac"), "train.plots=false"])
    watch_all, watch_part = Stopwatch(start_frames=64), Stopwatch(start_frames=64, timed_frames=96)
    Training(cfg, tmp_path, hooks=[watch_all, watch_part]).run()
    updates_at = {row["step"]: row["train/updates"] for row in read_metrics(tmp_path)}  # the log's count
    whole, part = watch_all.span(), watch_part.span()
    assert (whole["frames"], whole["updates"]) == (FRAMES - 64, updates_at[FRAMES] - updates_at[64])
    assert (part["frames"], part["updates"]) == (96, updates_at[160] - updates_at[64])
    assert 0 < part["seconds"] < whole["seconds"]


def test_a_stopwatch_that_never_started_says_so():
    with pytest.raises(RuntimeError, match="never went past 64 frames"):
        Stopwatch(start_frames=64).span()


def test_a_run_built_and_trained_under_no_grad_still_learns(compose_config, tmp_path):
    """The loop switches gradients on itself: the caller's grad mode (an evaluation script, a
    notebook under torch.no_grad) cannot turn training into an autograd error."""
    import torch

    from uavbls.training.loop import Training

    cfg = compose_config([*tiny_overrides("sac"), "train.plots=false"])
    with torch.no_grad():
        training = Training(cfg, tmp_path)
        training.train()
        training.close()
    assert training.agent.updates > 0
