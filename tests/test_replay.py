"""Replay helpers against independent computations (uavbls/algos/replay.py)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import MultiStepTransform

from uavbls.algos.replay import NStepReturns, annealed_beta, make_replay_buffer, mean_priority
from uavbls.config.schema import ReplayConfig


def random_batch(generator: torch.Generator, envs: int, steps: int) -> TensorDict:
    done = torch.rand(envs, steps, 1, generator=generator) < 0.2
    return TensorDict(
        {
            "observation": torch.randn(envs, steps, 2, generator=generator),
            "action": torch.randn(envs, steps, 1, generator=generator),
            "next": TensorDict(
                {
                    "observation": torch.randn(envs, steps, 2, generator=generator),
                    "reward": torch.randn(envs, steps, 1, generator=generator),
                    "done": done,
                    "terminated": done.clone(),
                },
                [envs, steps],
            ),
        },
        [envs, steps],
    )


@pytest.mark.parametrize("n_steps", [2, 3, 5])
def test_n_step_returns_equal_torchrls_multistep_transform_over_consecutive_batches(n_steps):
    """The window carried across batches gives what TorchRL's own transform gives, key by key,
    bit for bit, including batches shorter than the window."""
    generator = torch.Generator().manual_seed(n_steps)
    reference, ours = MultiStepTransform(n_steps, 0.97), NStepReturns(n_steps, 0.97)
    for steps in (4, 7, 1, 6, 3, 2):
        batch = random_batch(generator, 3, steps)
        expected, got = reference.inv(batch.clone()), ours(batch.clone())
        if expected is None:
            assert got is None
            continue
        keys = set(expected.keys(True, True))
        assert set(got.keys(True, True)) == keys
        for key in keys:
            assert torch.equal(expected[key], got[key]), key


def test_the_held_window_survives_a_state_round_trip():
    generator = torch.Generator().manual_seed(0)
    first, second = random_batch(generator, 2, 5), random_batch(generator, 2, 4)
    uninterrupted = NStepReturns(3, 0.9)
    uninterrupted(first.clone())
    resumed = NStepReturns(3, 0.9)
    resumed(first.clone())
    restored = NStepReturns(3, 0.9)
    restored.load_state_dict(resumed.state_dict(), torch.device("cpu"))
    expected, got = uninterrupted(second.clone()), restored(second.clone())
    for key in expected.keys(True, True):
        assert torch.equal(expected[key], got[key]), key


def test_mean_priority_is_the_mean_of_the_stored_priorities():
    replay = ReplayConfig(kind="prioritized", capacity=64, alpha=0.6, eps=1e-6)
    buffer = make_replay_buffer(replay, "prioritized", batch_size=8, device=torch.device("cpu"))
    buffer.extend(TensorDict({"x": torch.zeros(40, 1)}, [40]))
    td_error = torch.linspace(0.0, 3.0, 40)
    buffer.update_priority(torch.arange(40), td_error)
    expected = float(((td_error.double() + replay.eps) ** replay.alpha).mean())
    assert mean_priority(buffer) == pytest.approx(expected, rel=1e-5)


def test_per_beta_is_annealed_linearly_and_held_at_its_final_value():
    replay = ReplayConfig(kind="prioritized", beta_init=0.4, beta_final=1.0)
    assert [annealed_beta(replay, frames, 100) for frames in (0, 25, 100, 300)] == pytest.approx([0.4, 0.55, 1.0, 1.0])
