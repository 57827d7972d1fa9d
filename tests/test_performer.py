"""Tests for the FAVOR+ attention and Performer encoder (CPU, seeded, fast)."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from uavbls.models.performer import (
    MultiHeadAttention,
    PerformerEncoder,
    favor_attention,
    orthogonal_gaussian_projection,
    positive_random_features,
    redraw_favor_features,
)


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _exact_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    scores = q @ k.transpose(-2, -1) / math.sqrt(q.shape[-1])
    return torch.softmax(scores, dim=-1) @ v


def _qkv(scale: float = 0.5, seq: int = 32, dim: int = 16, seed: int = 0):
    g = _gen(seed)
    q = torch.randn(2, seq, dim, generator=g) * scale
    k = torch.randn(2, seq, dim, generator=g) * scale
    v = torch.randn(2, seq, dim, generator=g)
    return q, k, v


# --------------------------------------------------------------------------- projection


def test_projection_shape_orthogonal_blocks_and_chi_norms() -> None:
    dim, m = 8, 20  # two full blocks and a truncated third one
    w = orthogonal_gaussian_projection(m, dim, generator=_gen(1), dtype=torch.float64)
    assert w.shape == (m, dim)
    assert w.dtype == torch.float64
    norms = w.norm(dim=-1)
    for start in range(0, m, dim):
        block = w[start : start + dim]
        unit = block / block.norm(dim=-1, keepdim=True)
        gram = unit @ unit.T
        torch.testing.assert_close(gram, torch.eye(len(block), dtype=w.dtype), atol=1e-10, rtol=0)
    # Row lengths are chi(dim)-distributed, not all equal (as they would be for plain QR rows).
    assert norms.std() > 0.1
    big = orthogonal_gaussian_projection(4096, dim, generator=_gen(2), dtype=torch.float64)
    sq = big.norm(dim=-1) ** 2  # chi-square with dim d.o.f.: mean dim, variance 2*dim
    assert abs(sq.mean().item() - dim) < 0.3
    assert abs(sq.var().item() - 2 * dim) < 2.0


def test_projection_is_reproducible_with_generator() -> None:
    a = orthogonal_gaussian_projection(32, 16, generator=_gen(3))
    b = orthogonal_gaussian_projection(32, 16, generator=_gen(3))
    c = orthogonal_gaussian_projection(32, 16, generator=_gen(4))
    assert a.dtype == torch.get_default_dtype()
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


# --------------------------------------------------------------------------- features


@pytest.mark.parametrize("scale", [1.0, 30.0, 300.0])
@pytest.mark.parametrize("is_query", [True, False])
def test_positive_features_strictly_positive_and_finite(scale: float, is_query: bool) -> None:
    x = torch.randn(3, 10, 16, generator=_gen(5)) * scale
    w = orthogonal_gaussian_projection(64, 16, generator=_gen(6))
    phi = positive_random_features(x, w, is_query=is_query)
    assert phi.shape == (3, 10, 64)
    assert torch.isfinite(phi).all()
    assert (phi > 0).all()
    # The stabiliser pins the largest exponent to 0: max feature is (1 + eps)/sqrt(m) per row
    # for queries and per sequence for keys.
    peak = phi.amax(dim=-1) if is_query else phi.amax(dim=(-2, -1))
    torch.testing.assert_close(peak, torch.full_like(peak, (1 + 1e-6) / 8.0), atol=1e-8, rtol=1e-6)


def test_stabilisers_cancel_in_normalised_attention() -> None:
    """FAVOR+ with stabilisers equals the unstabilised estimator D^-1 phi(Q)(phi(K)^T V)."""
    q, k, v = (t.double() for t in _qkv(scale=0.8))
    w = orthogonal_gaussian_projection(128, 16, generator=_gen(7), dtype=torch.float64)
    s = 16**-0.25

    def raw(x: torch.Tensor) -> torch.Tensor:
        x = x * s
        return torch.exp(x @ w.T - 0.5 * (x * x).sum(-1, keepdim=True)) / math.sqrt(128)

    qf, kf = raw(q), raw(k)
    expected = (qf @ (kf.transpose(-2, -1) @ v)) / (qf @ kf.sum(-2).unsqueeze(-1))
    # eps=0: the stabilised computation is algebraically identical to the raw estimator.
    exact_match = favor_attention(q, k, v, w, eps=0.0)
    torch.testing.assert_close(exact_match, expected, atol=1e-10, rtol=1e-10)
    # Default eps only adds a small bias.
    torch.testing.assert_close(favor_attention(q, k, v, w), expected, atol=1e-3, rtol=0)


# --------------------------------------------------------------------------- attention


def _mean_error(m: int, q, k, v, exact, n_draws: int = 6) -> float:
    errs = []
    for s in range(n_draws):
        w = orthogonal_gaussian_projection(m, q.shape[-1], generator=_gen(100 + s))
        errs.append((favor_attention(q, k, v, w) - exact).abs().mean().item())
    return sum(errs) / len(errs)


def test_favor_approximates_softmax_attention_better_with_more_features() -> None:
    q, k, v = _qkv(scale=0.5)
    exact = _exact_attention(q, k, v)
    err_16 = _mean_error(16, q, k, v, exact)
    err_1024 = _mean_error(1024, q, k, v, exact)
    err_4096 = _mean_error(4096, q, k, v, exact)
    # Measured (6 draws): ~0.053, ~0.011, ~0.006; v entries are ~N(0, 1).
    assert err_1024 < 0.5 * err_16
    assert err_4096 < err_1024
    assert err_4096 < 0.012


def test_favor_attention_gradcheck() -> None:
    g = _gen(13)
    q, k, v = (torch.randn(1, 2, 5, 4, generator=g, dtype=torch.float64, requires_grad=True) for _ in range(3))
    w = orthogonal_gaussian_projection(6, 4, generator=g, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda a, b, c: favor_attention(a, b, c, w), (q, k, v))


def test_favor_output_is_convex_combination_of_values_for_large_norms() -> None:
    q, k, v = _qkv(scale=20.0)
    w = orthogonal_gaussian_projection(64, 16, generator=_gen(8))
    out = favor_attention(q, k, v, w)
    assert torch.isfinite(out).all()
    lo = v.amin(dim=-2, keepdim=True) - 1e-4
    hi = v.amax(dim=-2, keepdim=True) + 1e-4
    assert ((out >= lo) & (out <= hi)).all()


def test_favor_module_matches_softmax_module_with_same_weights() -> None:
    torch.manual_seed(0)
    exact = MultiHeadAttention(32, 4, kernel="softmax")
    approx = MultiHeadAttention(32, 4, kernel="favor", n_features=4096)
    missing, unexpected = approx.load_state_dict(exact.state_dict(), strict=False)
    assert missing == ["projection"] and unexpected == []
    x = torch.randn(2, 12, 32, generator=_gen(9)) * 0.5
    with torch.no_grad():
        ref, est = exact(x), approx(x)
    assert (est - ref).abs().mean() < 0.1 * ref.abs().mean()


LEAD_DIMS = [(), (3,), (2, 3)]


@pytest.mark.parametrize("kernel", ["favor", "softmax"])
def test_empty_batch(kernel: str) -> None:
    enc = PerformerEncoder(5, d_model=16, n_heads=2, kernel=kernel)
    assert enc(torch.randn(0, 4, 6, 5)).shape == (0, 4, 16)


@pytest.mark.parametrize("kernel", ["favor", "softmax"])
@pytest.mark.parametrize("lead", LEAD_DIMS)
def test_attention_shapes_and_gradients(kernel: str, lead: tuple[int, ...]) -> None:
    torch.manual_seed(1)
    mha = MultiHeadAttention(16, 4, kernel=kernel, n_features=32)
    x = torch.randn(*lead, 7, 16, requires_grad=True)
    y = mha(x)
    assert y.shape == (*lead, 7, 16)
    y.square().sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    for name, p in mha.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("kernel", ["favor", "softmax"])
@pytest.mark.parametrize("lead", LEAD_DIMS)
def test_encoder_shapes_and_gradients(kernel: str, lead: tuple[int, ...]) -> None:
    torch.manual_seed(2)
    enc = PerformerEncoder(5, d_model=16, n_heads=2, n_layers=2, kernel=kernel, n_features=16)
    assert enc.out_features == 16
    tokens = torch.randn(*lead, 6, 5, requires_grad=True)
    out = enc(tokens)
    assert out.shape == (*lead, 16)
    (out * torch.randn(out.shape, generator=_gen(10))).sum().backward()
    assert tokens.grad is not None and torch.isfinite(tokens.grad).all()
    assert tokens.grad.abs().sum() > 0
    for name, p in enc.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_encoder_is_permutation_invariant_and_batch_independent() -> None:
    torch.manual_seed(3)
    enc = PerformerEncoder(4, d_model=16, n_heads=2).eval()
    tokens = torch.randn(3, 9, 4)
    with torch.no_grad():
        out = enc(tokens)
        perm = enc(tokens[:, torch.randperm(9)])
        single = enc(tokens[1])
    torch.testing.assert_close(out, perm, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out[1], single, atol=1e-5, rtol=1e-5)


# --------------------------------------------------------------------------- redrawing


def test_projection_is_persistent_buffer() -> None:
    mha = MultiHeadAttention(16, 2, n_features=8)
    assert "projection" in dict(mha.named_buffers())
    assert "projection" in mha.state_dict()
    assert mha.projection is not None and mha.projection.shape == (8, 8)
    assert not mha.projection.requires_grad
    other = MultiHeadAttention(16, 2, n_features=8)
    other.load_state_dict(mha.state_dict())
    assert other.projection is not None and torch.equal(other.projection, mha.projection)
    assert "projection" not in MultiHeadAttention(16, 2, kernel="softmax").state_dict()


def test_redraw_features_in_place_and_seen_by_sharers() -> None:
    mha = MultiHeadAttention(16, 2, n_features=8)
    sharer = MultiHeadAttention(16, 2, n_features=8)
    sharer.projection = mha.projection  # same tensor object: e.g. collector vs. loss policy
    buf = mha.projection
    assert buf is not None
    before = buf.clone()
    ptr = buf.data_ptr()

    mha.redraw_features(_gen(11))
    assert mha.projection is buf
    assert buf.data_ptr() == ptr
    assert not torch.equal(buf, before)
    assert sharer.projection is buf and torch.equal(sharer.projection, buf)
    expected = orthogonal_gaussian_projection(8, 8, generator=_gen(11))
    assert torch.equal(buf, expected)


def _attentions(module: nn.Module) -> list[MultiHeadAttention]:
    return [m for m in module.modules() if isinstance(m, MultiHeadAttention)]


def test_redraw_favor_features_counts_and_skips_softmax() -> None:
    favor_enc = PerformerEncoder(3, d_model=16, n_heads=2, n_layers=3, kernel="favor")
    soft_enc = PerformerEncoder(3, d_model=16, n_heads=2, n_layers=2, kernel="softmax")
    extra = MultiHeadAttention(16, 2)
    both = nn.ModuleList([favor_enc, soft_enc, extra])
    favor_attns = [*_attentions(favor_enc), extra]
    assert len(favor_attns) == 4
    before = [a.projection.clone() for a in favor_attns if a.projection is not None]
    assert len(before) == 4
    assert redraw_favor_features(soft_enc) == 0
    assert redraw_favor_features(both, generator=_gen(12)) == 4
    for attn, old in zip(favor_attns, before, strict=True):
        assert attn.projection is not None and not torch.equal(attn.projection, old)
    soft_attns = _attentions(soft_enc)
    assert len(soft_attns) == 2 and all(a.projection is None for a in soft_attns)
    with pytest.raises(RuntimeError, match="favor"):
        soft_attns[0].redraw_features()


# --------------------------------------------------------------------------- validation


def test_bad_kernel_name_raises() -> None:
    with pytest.raises(ValueError, match=r"kernel.*'linear'"):
        MultiHeadAttention(16, 2, kernel="linear")
    with pytest.raises(ValueError, match="kernel"):
        PerformerEncoder(3, kernel="Favor")


def test_d_model_not_divisible_by_heads_raises() -> None:
    with pytest.raises(ValueError, match=r"d_model.*n_heads"):
        MultiHeadAttention(10, 3)
    with pytest.raises(ValueError, match="d_model"):
        PerformerEncoder(3, d_model=30, n_heads=4)


def test_wrong_token_dim_raises() -> None:
    enc = PerformerEncoder(3, d_model=16, n_heads=2)
    with pytest.raises(ValueError, match=r"\(2, 5, 4\)"):
        enc(torch.randn(2, 5, 4))
