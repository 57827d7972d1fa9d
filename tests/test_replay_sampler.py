"""The plain-torch PER sampler against TorchRL's compiled one (CPU, seeded, fast).

Statistical tolerances. A sample of N draws from P gives counts c_i with
χ² = Σ (c_i − N·P_i)² / (N·P_i) ~ χ²(n − 1). We reject above the 1 − 1e-4 quantile (≈ 114 for
n − 1 = 63, from the Wilson–Hilferty approximation), so a correct sampler fails one random seed in
10⁴ (and the seeds here are fixed, so the tests are deterministic). A real mismatch is far
louder: e.g. forgetting α = 0.6 on these priorities gives χ² in the tens of thousands at
N = 200 000. The per-item check |ĉ_i/N − P_i| ≤ 5·sqrt(P_i(1 − P_i)/N) fails a correct sampler
with probability ≤ 64 · 5.7e-7 ≈ 4e-5.
"""

from __future__ import annotations

import io
import math
import warnings

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import PrioritizedSampler, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import prioritized as trl_prioritized

from uavbls import replay_sampler
from uavbls.replay_sampler import (
    TorchPrioritizedSampler,
    compiled_sum_tree_available,
    make_prioritized_sampler,
    make_replay_buffer_with_sampler,
)

N_ITEMS = 64
ALPHA, BETA, EPS = 0.6, 0.4, 1e-6

needs_compiled = pytest.mark.skipif(
    not compiled_sum_tree_available(), reason="TorchRL's compiled sum-tree does not load here"
)


# ---------------------------------------------------------------------- helpers
def _chi2_quantile(dof: int, z: float = 3.719) -> float:
    """Wilson–Hilferty approximation of the χ²(dof) quantile at the normal quantile z (3.719 ↔ 1 − 1e-4)."""
    c = 2.0 / (9.0 * dof)
    return dof * (1.0 - c + z * math.sqrt(c)) ** 3


def _assert_follows(index: torch.Tensor, probs: torch.Tensor) -> None:
    """The drawn ``index`` are consistent with the exact probabilities ``probs`` (see the module docstring)."""
    counts = torch.bincount(index.flatten().cpu(), minlength=probs.numel()).double()
    assert counts.numel() == probs.numel(), "an index outside the buffer was drawn"
    total = counts.sum()
    probs = probs.double().cpu()
    support = probs > 0
    assert counts[~support].sum() == 0, "an item with zero probability was drawn"
    expected = total * probs[support]
    chi2 = float(((counts[support] - expected) ** 2 / expected).sum())
    assert chi2 < _chi2_quantile(int(support.sum()) - 1), f"chi2={chi2:.1f}"
    freq = counts / total
    bound = 5.0 * torch.sqrt(probs * (1 - probs) / total)
    worst = float(((freq - probs).abs() - bound).max())
    assert worst <= 0, f"max |freq - P| exceeds 5 sigma by {worst:.2e}"


def _varied_priorities(n: int = N_ITEMS, seed: int = 0) -> torch.Tensor:
    """Raw priorities spread over three decades, in a shuffled order."""
    g = torch.Generator().manual_seed(seed)
    return torch.logspace(-2, 1, n)[torch.randperm(n, generator=g)]


def _data(n: int, td_error: torch.Tensor | None = None, start: int = 0) -> TensorDict:
    td = TensorDict({"obs": torch.arange(start, start + n, dtype=torch.float32).unsqueeze(-1)}, [n])
    if td_error is not None:
        td["td_error"] = td_error
    return td


def _stored(sampler: PrioritizedSampler) -> tuple[torch.Tensor, torch.Tensor]:
    """(v_i = (p_i + eps)^alpha for every slot, which slots were written), for either backend."""
    if isinstance(sampler, TorchPrioritizedSampler):
        return sampler._priority.clone(), sampler._written.clone()
    everything = torch.arange(sampler.max_size)
    values = torch.as_tensor(sampler._sum_tree[everything])
    written = torch.as_tensor(sampler._min_tree[everything]) < torch.finfo(torch.float32).max
    return values, written


def _pair(capacity: int = N_ITEMS, **kwargs) -> tuple[TorchPrioritizedSampler, PrioritizedSampler]:
    args = (capacity, kwargs.pop("alpha", ALPHA), kwargs.pop("beta", BETA), kwargs.pop("eps", EPS))
    return TorchPrioritizedSampler(*args, **kwargs), PrioritizedSampler(*args, **kwargs)


def _assert_same_state(ours: TorchPrioritizedSampler, theirs: PrioritizedSampler) -> None:
    ours_values, ours_written = _stored(ours)
    their_values, their_written = _stored(theirs)
    assert torch.equal(ours_written, their_written)
    torch.testing.assert_close(ours_values, their_values, rtol=1e-6, atol=0)
    assert float(ours.default_priority) == pytest.approx(float(theirs.default_priority), rel=1e-6)


# ---------------------------------------------------------------------- same P(i) and w_i
@needs_compiled
def test_same_probabilities_and_weights_as_torchrl() -> None:
    ours, theirs = _pair()
    buffers = [make_replay_buffer_with_sampler(s, N_ITEMS, batch_size=32) for s in (ours, theirs)]
    priority = _varied_priorities()
    for rb in buffers:
        rb.extend(_data(N_ITEMS, priority))
    _assert_same_state(ours, theirs)

    # Exact P(i) of ours, analytically: v_i / Σ v_j with v_i = (p_i + eps)^α ...
    probs = ours.probabilities(N_ITEMS)
    v = (priority.double() + EPS) ** ALPHA
    torch.testing.assert_close(probs, v / v.sum(), rtol=1e-6, atol=0)
    # ... against TorchRL's sampler, empirically (its own RNG: np.random, no buffer generator).
    np.random.seed(0)
    their_index, their_info = theirs.sample(buffers[1]._storage, 200_000)
    _assert_follows(their_index, probs)
    torch.manual_seed(0)
    our_index, our_info = ours.sample(buffers[0]._storage, 200_000)
    _assert_follows(our_index, probs)

    # Same importance weights for the indices TorchRL drew; they are (v_i / v_min)^-β,
    # i.e. the PER weights (n·P(i))^-β normalised by their maximum over the whole buffer.
    ours_w = ours.importance_weights(their_index, N_ITEMS)
    assert ours_w.dtype == their_info["priority_weight"].dtype == torch.float32
    torch.testing.assert_close(ours_w, their_info["priority_weight"], rtol=1e-5, atol=0)
    per = (N_ITEMS * probs) ** -BETA
    torch.testing.assert_close(ours_w.double(), (per / per.max())[their_index], rtol=1e-5, atol=0)
    torch.testing.assert_close(our_info["priority_weight"], ours.importance_weights(our_index, N_ITEMS))
    assert float(our_info["priority_weight"].max()) == pytest.approx(1.0)


@needs_compiled
@pytest.mark.parametrize(("alpha", "within_buffer"), [(0.6, False), (0.6, True), (1.0, True)])
def test_new_items_and_updates_match_torchrl(alpha: float, within_buffer: bool) -> None:
    """Same writes and updates through a TensorDictReplayBuffer → same stored priorities and max."""
    ours, theirs = _pair(alpha=alpha, max_priority_within_buffer=within_buffer)
    buffers = [make_replay_buffer_with_sampler(s, N_ITEMS, batch_size=16) for s in (ours, theirs)]
    g = torch.Generator().manual_seed(1)
    priority = _varied_priorities()

    def both(step) -> None:
        for rb in buffers:
            step(rb)
        _assert_same_state(ours, theirs)

    both(lambda rb: rb.extend(_data(40, priority[:40])))
    # New items without a td_error get the current max priority, in both.
    max_raw = float(priority[:40].max())
    both(lambda rb: rb.extend(_data(10, start=40)))
    assert float(ours.default_priority) == pytest.approx(max_raw)
    torch.testing.assert_close(ours._priority[40:50].double(), torch.full((10,), (max_raw + EPS) ** alpha).double())
    # Updates, with repeated indices (the last value wins in TorchRL's trees).
    index = torch.randint(0, 50, (30,), generator=g)
    index[5] = index[20] = 7
    new = torch.rand(30, generator=g) * 20
    both(lambda rb: rb.update_priority(index, new))
    # Wrap around: overwrite slots 50..63 and 0..15 (possibly the max-priority slot).
    both(lambda rb: rb.extend(_data(30, priority[30:60], start=50)))
    both(lambda rb: rb.extend(_data(5, start=80)))
    # A sampled-and-trained batch coming back through update_tensordict_priority.
    sample = TensorDict(
        {"index": torch.tensor([3, 3, 9, 60, 0]), "td_error": torch.tensor([0.5, 0.1, 30.0, 2.0, 1e-3])}, [5]
    )
    both(lambda rb: rb.update_tensordict_priority(sample.clone()))
    # The max-priority item itself gets a small priority.
    top = int(ours._tree_argmax()[1])
    both(lambda rb: rb.update_priority(torch.tensor([top]), torch.tensor([0.01])))
    torch.testing.assert_close(
        ours.probabilities(N_ITEMS), _stored(theirs)[0].double() / _stored(theirs)[0].double().sum()
    )


@needs_compiled
def test_state_dict_round_trip_and_from_torchrl(tmp_path) -> None:
    ours, theirs = _pair()
    buffers = [make_replay_buffer_with_sampler(s, N_ITEMS) for s in (ours, theirs)]
    for rb in buffers:
        rb.extend(_data(50, _varied_priorities()[:50]))
        rb.update_priority(torch.tensor([1, 2, 3]), torch.tensor([40.0, 0.0, 3.0]))

    # Ours → bytes → a fresh sampler: plain tensors, so torch.load(weights_only=True) works.
    blob = io.BytesIO()
    torch.save(ours.state_dict(), blob)
    blob.seek(0)
    restored = TorchPrioritizedSampler(N_ITEMS, 0.1, 0.9)  # alpha/beta/eps come from the state
    restored.load_state_dict(torch.load(blob, weights_only=True))
    assert (restored.alpha, restored.beta, restored._eps) == (ALPHA, BETA, EPS)
    assert torch.equal(restored._priority, ours._priority) and torch.equal(restored._written, ours._written)
    assert float(restored.default_priority) == float(ours.default_priority) == pytest.approx(40.0)
    torch.testing.assert_close(restored.probabilities(50), ours.probabilities(50), rtol=0, atol=0)

    # TorchRL's state_dict (compiled trees inside) loads into ours.
    from_torchrl = TorchPrioritizedSampler(N_ITEMS, ALPHA, BETA, EPS)
    from_torchrl.load_state_dict(theirs.state_dict())
    _assert_same_state(from_torchrl, theirs)

    # dumps/loads share TorchRL's on-disk format, both ways.
    theirs.dumps(tmp_path / "torchrl")
    loaded = TorchPrioritizedSampler(N_ITEMS, ALPHA, BETA, EPS)
    loaded.loads(tmp_path / "torchrl")
    _assert_same_state(loaded, theirs)
    ours.dumps(tmp_path / "ours")
    loaded_back = PrioritizedSampler(N_ITEMS, ALPHA, BETA, EPS)
    loaded_back.loads(tmp_path / "ours")
    _assert_same_state(ours, loaded_back)

    # A buffer checkpoint carries the priorities too.
    fresh = make_replay_buffer_with_sampler(TorchPrioritizedSampler(N_ITEMS, ALPHA, BETA, EPS), N_ITEMS)
    fresh.load_state_dict(buffers[0].state_dict())
    assert torch.equal(fresh.sampler._priority, ours._priority)


def test_state_dict_round_trip_without_compiled_tree() -> None:
    sampler = TorchPrioritizedSampler(16, ALPHA, BETA, EPS, max_priority_within_buffer=True)
    sampler.update_priority(torch.arange(10), torch.linspace(0.1, 5.0, 10))
    restored = TorchPrioritizedSampler(16, ALPHA, BETA, EPS, max_priority_within_buffer=True)
    restored.load_state_dict(sampler.state_dict())
    assert torch.equal(restored._priority, sampler._priority)
    assert float(restored.default_priority) == pytest.approx(5.0)
    sampler.update_priority(torch.tensor([0]), torch.tensor([100.0]))  # restored is a copy
    assert float(restored.default_priority) == pytest.approx(5.0)
    with pytest.raises(RuntimeError, match="max_capacity"):
        TorchPrioritizedSampler(8, ALPHA, BETA).load_state_dict(sampler.state_dict())


# ---------------------------------------------------------------------- backend selection
@pytest.fixture
def compiled_tree_broken(monkeypatch):
    """What TorchRL looks like when ``from torchrl._torchrl import ...`` failed at its import."""
    monkeypatch.setattr(trl_prioritized, "SumSegmentTreeFp32", None)
    monkeypatch.setattr(replay_sampler, "_FALLBACK_WARNED", False)


def _fallback_warnings(caught: list[warnings.WarningMessage]) -> list[str]:
    return [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning) and "sum-tree" in str(w.message)]


@pytest.mark.usefixtures("compiled_tree_broken")
def test_auto_falls_back_with_one_warning() -> None:
    assert not compiled_sum_tree_available()
    with pytest.raises(RuntimeError, match="not available"):  # TorchRL's own sampler is unusable
        PrioritizedSampler(8, ALPHA, BETA)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = make_prioritized_sampler(8, ALPHA, BETA, EPS, backend="auto")
        second = make_prioritized_sampler(8, ALPHA, BETA, EPS, backend="auto")
    assert isinstance(first, TorchPrioritizedSampler) and isinstance(second, TorchPrioritizedSampler)
    messages = _fallback_warnings(caught)
    assert len(messages) == 1
    message = messages[0]
    for needle in ("could not be loaded", "SumSegmentTreeFp32", "plain torch", "O(N)", "torch==2.14", "torchrl==0.14"):
        assert needle in message, needle
    assert (first._alpha, first._beta, first._eps, first.max_size) == (ALPHA, BETA, EPS, 8)


@pytest.mark.usefixtures("compiled_tree_broken")
def test_torch_backend_never_warns_and_torchrl_backend_raises() -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(2):
            assert isinstance(make_prioritized_sampler(8, ALPHA, BETA, EPS, backend="torch"), TorchPrioritizedSampler)
    assert _fallback_warnings(caught) == []
    assert not replay_sampler._FALLBACK_WARNED  # "torch" did not use up the auto warning
    with pytest.raises(RuntimeError, match=r"backend='torchrl'.*cannot be loaded.*torch==2\.14"):
        make_prioritized_sampler(8, ALPHA, BETA, EPS, backend="torchrl")
    with pytest.raises(ValueError, match="backend"):
        make_prioritized_sampler(8, ALPHA, BETA, EPS, backend="cuda")


def test_abi_error_text_is_reported(monkeypatch) -> None:
    """A tree that blows up when built (as an ABI mismatch can) is caught and quoted."""

    class Broken:
        def __init__(self, *args):
            raise OSError("undefined symbol: _ZN3c1017RegisterOperators")

    monkeypatch.setattr(trl_prioritized, "MinSegmentTreeFp64", Broken)
    monkeypatch.setattr(replay_sampler, "_FALLBACK_WARNED", False)
    assert not compiled_sum_tree_available()
    with pytest.warns(RuntimeWarning, match="undefined symbol: _ZN3c1017RegisterOperators"):
        assert isinstance(make_prioritized_sampler(8, ALPHA, BETA), TorchPrioritizedSampler)


@needs_compiled
def test_auto_uses_torchrl_when_available(monkeypatch) -> None:
    monkeypatch.setattr(replay_sampler, "_FALLBACK_WARNED", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sampler = make_prioritized_sampler(8, ALPHA, BETA, EPS)
    assert type(sampler) is PrioritizedSampler and _fallback_warnings(caught) == []
    assert type(make_prioritized_sampler(8, ALPHA, BETA, EPS, backend="torchrl")) is PrioritizedSampler


# ---------------------------------------------------------------------- end to end
def test_buffer_end_to_end_follows_updated_priorities() -> None:
    sampler = TorchPrioritizedSampler(N_ITEMS, ALPHA, BETA, EPS)
    rb = make_replay_buffer_with_sampler(sampler, N_ITEMS, generator=torch.Generator().manual_seed(0))
    assert isinstance(rb, TensorDictReplayBuffer)
    rb.extend(_data(N_ITEMS))

    sample = rb.sample(16)
    assert sample.batch_size == torch.Size([16])
    assert {"index", "priority_weight", "obs"} <= set(sample.keys())
    assert torch.equal(sample["obs"].squeeze(-1).long(), sample["index"])
    torch.testing.assert_close(sample["priority_weight"], torch.ones(16))  # all new items: max priority 1

    sample["td_error"] = 10.0 + sample["index"].float()  # a function of the index: repeats agree
    rb.update_tensordict_priority(sample)

    raw = torch.ones(N_ITEMS, dtype=torch.float64)
    raw[sample["index"]] = 10.0 + sample["index"].double()
    v = (raw + EPS) ** ALPHA
    expected = v / v.sum()
    torch.testing.assert_close(sampler.probabilities(N_ITEMS), expected, rtol=1e-6, atol=0)

    big = rb.sample(100_000)
    _assert_follows(big["index"], expected)
    weights = (v / v.min()) ** -BETA
    torch.testing.assert_close(big["priority_weight"].double(), weights[big["index"]], rtol=1e-5, atol=0)
    assert float(big["priority_weight"].max()) == pytest.approx(1.0)  # an untouched item was drawn


@needs_compiled
def test_buffer_update_path_matches_torchrl() -> None:
    ours, theirs = _pair()
    buffers = [make_replay_buffer_with_sampler(s, N_ITEMS, batch_size=16) for s in (ours, theirs)]
    for rb in buffers:
        rb.extend(_data(N_ITEMS))
    sample = buffers[0].sample()
    sample["td_error"] = torch.linspace(0.0, 3.0, 16)
    for rb in buffers:
        rb.update_tensordict_priority(sample.clone())
    _assert_same_state(ours, theirs)


def test_deterministic_under_seed_and_generator() -> None:
    def draws(generator: torch.Generator | None) -> torch.Tensor:
        sampler = TorchPrioritizedSampler(N_ITEMS, ALPHA, BETA, EPS)
        rb = make_replay_buffer_with_sampler(sampler, N_ITEMS, batch_size=256, generator=generator)
        rb.extend(_data(N_ITEMS, _varied_priorities()))
        return rb.sample()["index"]

    assert torch.equal(draws(torch.Generator().manual_seed(3)), draws(torch.Generator().manual_seed(3)))
    torch.manual_seed(5)
    first = draws(None)
    torch.manual_seed(5)
    assert torch.equal(first, draws(None))


def test_edge_cases() -> None:
    sampler = TorchPrioritizedSampler(8, ALPHA, BETA, EPS)
    rb = make_replay_buffer_with_sampler(sampler, 8)
    with pytest.raises(RuntimeError, match="empty storage"):
        sampler.sample(rb._storage, 4)
    rb.extend(_data(4, torch.tensor([1.0, 0.0, 2.0, 3.0])))
    # -1 (MaxValueWriter's "not kept") is skipped; float64 priorities are accepted.
    sampler.update_priority(torch.tensor([-1, 2]), torch.tensor([50.0, 4.0], dtype=torch.float64))
    assert float(sampler.default_priority) == pytest.approx(4.0)
    # A scalar priority for several indices.
    sampler.update_priority(torch.tensor([0, 1]), 0.5)
    torch.testing.assert_close(sampler._priority[:2], torch.full((2,), (0.5 + EPS) ** ALPHA))
    # Only the 4 stored items are ever drawn, never the unwritten slots.
    index, info = sampler.sample(rb._storage, 10_000)
    assert int(index.max()) <= 3 and info["priority_weight"].shape == (10_000,)
    # alpha annealing re-transforms the stored values (as TorchRL's setter does).
    before = sampler._priority[:4].double() ** (1 / ALPHA) - EPS
    sampler.alpha = 1.0
    torch.testing.assert_close(sampler._priority[:4].double(), before + EPS, rtol=1e-5, atol=0)
    # empty() resets the priorities and the max.
    rb.empty()
    assert not bool(sampler._written.any()) and float(sampler.default_priority) == 1.0
    with pytest.raises(ValueError, match="alpha"):
        TorchPrioritizedSampler(8, -1.0, BETA)
