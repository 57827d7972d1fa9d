"""FAVOR+ attention and a small Performer encoder.

Implements the positive orthogonal random features (FAVOR+) of Choromanski et al.,
"Rethinking Attention with Performers" (ICLR 2021), written from the paper's equations:

* softmax kernel  SM(x, y) = exp(x . y)
* positive random features  phi(x) = exp(-|x|^2 / 2) / sqrt(m) * [exp(w_1 . x), ..., exp(w_m . x)]
  with w_j ~ N(0, I_d), so that E[phi(x) . phi(y)] = SM(x, y)
* orthogonal random features (ORF): the w_j are made exactly orthogonal within blocks of d rows,
  which keeps each w_j marginally Gaussian but lowers the estimator's variance
* bidirectional attention  Attention(Q, K, V) = D^-1 phi(Q) (phi(K)^T V),
  D = diag(phi(Q) (phi(K)^T 1)), computed in O(seq * m * d) time and memory.

Exact softmax attention needs exp(q . k / sqrt(d)); we get it by feeding q * d^-1/4 and
k * d^-1/4 to the features (done inside :func:`favor_attention`).

With few tokens (the RL actor's K = 4 observations, or its N + 1 sensor tokens) the attention runs
on hand-written forward and backward kernels (:func:`_fast_path`): the same function and gradient
as the autograd reference, :func:`_favor_attention_reference`; the actor's attention layer takes
60-75% of the reference's time on CPU (the bench_performer_update benchmark).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = [
    "FeatureRedraw",
    "MultiHeadAttention",
    "PerformerEncoder",
    "favor_attention",
    "orthogonal_gaussian_projection",
    "positive_random_features",
    "redraw_favor_features",
]

_KERNELS = ("favor", "softmax")
_EPS = 1e-6  # favor_attention's default, which MultiHeadAttention uses
_LOG2_E = math.log2(math.e)


def orthogonal_gaussian_projection(
    n_features: int,
    dim: int,
    *,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype | None = None,
) -> Tensor:
    """Draw an ORF projection matrix of shape ``(n_features, dim)``.

    Rows come in blocks of ``dim`` exactly orthonormal rows (QR of a Gaussian block, the last
    block truncated); each row is then rescaled by the norm of an independent ``N(0, I_dim)``
    vector so that every row has the length distribution (chi with ``dim`` d.o.f.) of a Gaussian
    vector, which is what keeps the softmax-kernel estimator unbiased.

    Sampling happens on the generator's device (CPU when no generator is given and no device),
    in float64 for an accurate QR, and the result is moved to ``device``/``dtype``.
    """
    if n_features < 1 or dim < 1:
        raise ValueError(f"n_features and dim must be >= 1, got n_features={n_features}, dim={dim}")
    if generator is not None:
        sample_device = generator.device
    else:
        sample_device = torch.device(device) if device is not None else torch.device("cpu")
    n_blocks = math.ceil(n_features / dim)
    gauss = torch.randn(n_blocks, dim, dim, generator=generator, device=sample_device, dtype=torch.float64)
    q, r = torch.linalg.qr(gauss)
    # QR alone is not Haar-distributed: fixing the signs by diag(R) makes it so (Mezzadri 2007),
    # so the orthogonal rows are marginally uniform on the sphere like normalised Gaussians.
    q = q * torch.sign(torch.diagonal(r, dim1=-2, dim2=-1)).unsqueeze(-2)
    # Columns of q are orthonormal; transpose so rows are, then stack the blocks.
    rows = q.transpose(-2, -1).reshape(n_blocks * dim, dim)[:n_features]
    norms = torch.randn(n_features, dim, generator=generator, device=sample_device, dtype=torch.float64).norm(
        dim=-1, keepdim=True
    )
    out = rows * norms
    return out.to(
        device=device if device is not None else sample_device,
        dtype=dtype or torch.get_default_dtype(),
    )


def positive_random_features(x: Tensor, projection: Tensor, *, is_query: bool, eps: float = 1e-6) -> Tensor:
    """Positive random features of the softmax kernel ``exp(x . y)``.

    ``x``: (..., seq, dim), used as given (no d^-1/4 scaling here); ``projection``: (m, dim).
    Returns (..., seq, m) with ``phi(x) = (exp(w . x - |x|^2/2 - c) + eps) / sqrt(m)``.

    The stabiliser ``c`` is the max of the exponent, per row for queries and over the whole
    sequence (and all features) of each leading index for keys. Both only rescale phi(Q) by a
    per-query constant and phi(K) by one constant, which cancel in the normalised attention
    D^-1 phi(Q)(phi(K)^T V); hence the features no longer estimate the *unnormalised* kernel.
    ``c`` is detached because it is a constant of the normalised output.
    """
    m = projection.shape[0]
    exponent = x @ projection.transpose(-2, -1).to(x.dtype)  # (..., seq, m)
    exponent = exponent - 0.5 * (x * x).sum(dim=-1, keepdim=True)
    # Queries: one constant per row (cancels in D^-1). Keys: one constant for the whole sequence
    # of each leading index (cancels between numerator and denominator).
    reduce_dims = (-1,) if is_query else (-2, -1)
    stab = exponent.detach().amax(dim=reduce_dims, keepdim=True)
    # exp(a - c) / sqrt(m) == exp(a - c - log(m)/2). Subtracting in place (subtraction's backward
    # needs neither operand) saves two (..., seq, m) temporaries; c first, on its own, so the max
    # entry becomes exactly 0 even when |a| is huge. eps keeps every feature strictly positive
    # where exp underflows.
    exponent.sub_(stab).sub_(0.5 * math.log(m))
    return torch.exp(exponent) + eps / math.sqrt(m)


def _small_bmm(a: Tensor, b: Tensor) -> Tensor:
    """``torch.bmm(a, b)`` for batches of tiny matrices, a: (N, S, K), b: (N, K, E).

    On CPU, MKL's batched GEMM is slow when the contraction K is below 8 and E is at most 16: the
    Performer actor's (4 x 4) @ (4 x 16) per head and sample took 1.8 ms for 2048 of them on the
    project's 2-core CPU (MKL 2024.2, AVX2), against 0.56 ms as K broadcast multiply-adds, which
    this does there; the sum is the same, taken in another order.
    """
    k, e = a.shape[-1], b.shape[-1]
    if k >= 8 or e > 16 or k == 0 or a.device.type != "cpu":
        return torch.bmm(a, b)
    out = torch.empty(*a.shape[:-1], e, dtype=a.dtype, device=a.device)
    torch.mul(a[..., 0:1], b[..., 0:1, :], out=out)
    for t in range(1, k):
        out.addcmul_(a[..., t : t + 1], b[..., t : t + 1, :])
    return out


def _favor_features(x: Tensor, scaled_projection: Tensor, scale: float, *, is_query: bool, eps: float, keep: bool):
    """Positive features of (n, seq, dim) ``x``, as :func:`positive_random_features` of ``x * scale``
    up to the constant factor 1/sqrt(m), which cancels in the normalised attention.

    Returns ``(exp_part, features)`` with ``features = exp_part + eps``; ``exp_part`` is
    exp(exponent - stabiliser), the factor the exponent's gradient is multiplied by (only when
    ``keep``: otherwise the features overwrite it).
    """
    n, seq, dim = x.shape
    flat = x.reshape(n * seq, dim)
    # The exponent a = (s x) . w - |s x|^2 / 2 in base 2, log2(e) a, so that exp(a - c) is taken as
    # exp2 (half the time of exp on CPU); addmm writes the -|s x|^2/2 into the product's output.
    neg_half_sq = (flat * flat).sum(-1, keepdim=True).mul_(-0.5 * _LOG2_E * scale * scale)
    exponent = torch.addmm(neg_half_sq, flat, scaled_projection.t(), alpha=_LOG2_E).view(n, seq, -1)
    stab = exponent.amax(dim=(-1,) if is_query else (-2, -1), keepdim=True)
    exp_part = exponent.sub_(stab).exp2_()  # the max entry becomes exactly 2^0 = 1
    return exp_part, (exp_part + eps if keep else exp_part.add_(eps))


def _favor_forward(q: Tensor, k: Tensor, v: Tensor, projection: Tensor, eps: float, keep: bool):
    """The quadratic association of :func:`favor_attention` on (n, seq, .) tensors, outside autograd.

    Returns ``(numerator, denominator, saved)``: phi(Q)(phi(K)^T V), phi(Q)(phi(K)^T 1) clamped
    to the smallest normal number, and (``keep`` only) what :func:`_favor_backward` needs.
    """
    scale = q.shape[-1] ** -0.25
    scaled = projection.to(q.dtype) * scale
    q_exp, q_feat = _favor_features(q, scaled, scale, is_query=True, eps=eps, keep=keep)
    k_exp, k_feat = _favor_features(k, scaled, scale, is_query=False, eps=eps, keep=keep)
    attn = torch.bmm(q_feat, k_feat.transpose(1, 2))  # (n, seq_q, seq_k)
    # D = phi(Q) (phi(K)^T 1) = (phi(Q) phi(K)^T) 1: the row sums of the feature products.
    denominator = attn.sum(-1, keepdim=True)
    tiny = torch.finfo(denominator.dtype).tiny
    clamped = denominator.clamp_min(tiny)
    saved = (q, k, v, scaled, q_exp, q_feat, k_exp, k_feat, attn, denominator >= tiny) if keep else None
    return _small_bmm(attn, v), clamped, saved


def _favor_backward(saved: tuple[Tensor, ...], grad_num: Tensor, grad_den: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Gradients of q, k, v from those of the numerator and (clamped) denominator: what autograd
    computes through the reference code (stabilisers detached), with fewer and cheaper kernels."""
    q, k, v, scaled, q_exp, q_feat, k_exp, k_feat, attn, unclamped = saved
    grad_den = grad_den.mul_(unclamped)  # clamp_min passes no gradient where it was active
    # num = A V and D = A 1: dL/dA = dL/dnum V^T + dL/dD 1^T
    grad_attn = torch.baddbmm(grad_den, grad_num, v.transpose(1, 2))
    grad_v = _small_bmm(attn.transpose(1, 2), grad_num)
    grads = []
    for x, exp_part, grad_feat in (
        (q, q_exp, _small_bmm(grad_attn, k_feat)),
        (k, k_exp, _small_bmm(grad_attn.transpose(1, 2), q_feat)),
    ):
        n, seq, dim = x.shape
        grad_exponent = grad_feat.mul_(exp_part).view(n * seq, -1)  # d exp(a - c)/da, c detached
        # exponent a = x . (s w) - s^2 |x|^2 / 2:  dL/dx = dL/da (s W) - s^2 x sum_m dL/da
        row_sum = grad_exponent.sum(-1, keepdim=True)
        grad_x = torch.mm(grad_exponent, scaled)
        grads.append(grad_x.addcmul_(x.reshape(n * seq, dim), row_sum, value=-(dim**-0.5)).view(n, seq, dim))
    return grads[0], grads[1], grad_v


def _quadratic_is_cheaper(seq_q: int, seq_k: int, m: int, dv: int) -> bool:
    """Whether (phi(Q) phi(K)^T) V costs fewer multiplications than phi(Q) (phi(K)^T V)."""
    return seq_q * seq_k * (m + dv + 1) < (seq_q + seq_k) * m * (dv + 1)


class _FavorAttention(torch.autograd.Function):
    """:func:`favor_attention`'s quadratic association on (n, seq, .) tensors."""

    @staticmethod
    def forward(ctx, q: Tensor, k: Tensor, v: Tensor, projection: Tensor, eps: float) -> Tensor:
        num, den, saved = _favor_forward(q, k, v, projection, eps, keep=True)
        out = num.div_(den)
        ctx.save_for_backward(*saved, den, out)
        return out

    @staticmethod
    def backward(ctx, grad: Tensor):
        *saved, den, out = ctx.saved_tensors
        grad_num = grad / den
        grad_den = (grad_num * out).sum(-1, keepdim=True).neg_()  # out = num / D
        return *_favor_backward(tuple(saved), grad_num, grad_den), None, None


class _PackedFavorAttention(torch.autograd.Function):
    """FAVOR+ self-attention of :class:`MultiHeadAttention` from its packed projections:
    qkv (B, S, 3 d) as [q | k | v], heads inside each, to the heads' outputs (B, S, d).

    One copy lays q, k and v out head-major for the per-head products, and the output and the
    gradient of qkv are written straight into the token-major layouts the linear layers use: no
    autograd views, splits or transposes in between (which cost a copy each way)."""

    @staticmethod
    def forward(ctx, qkv: Tensor, projection: Tensor, n_heads: int, eps: float) -> Tensor:
        out, saved = _packed_favor_forward(qkv, projection, n_heads, eps, keep=True)
        ctx.save_for_backward(*saved, out)
        ctx.n_heads = n_heads
        return out

    @staticmethod
    def backward(ctx, grad: Tensor):
        *saved, den, out = ctx.saved_tensors
        batch, seq, d = out.shape
        heads = ctx.n_heads
        # (B, S, d) -> (B, H, S, hd) views of the token-major tensors
        grad_heads = grad.reshape(batch, seq, heads, d // heads).transpose(1, 2)
        out_heads = out.view(batch, seq, heads, d // heads).transpose(1, 2)
        grad_num = torch.empty(batch * heads, seq, d // heads, dtype=grad.dtype, device=grad.device)
        torch.div(grad_heads, den.view(batch, heads, seq, 1), out=grad_num.view(batch, heads, seq, -1))
        grad_den = (grad_num.view(batch, heads, seq, -1) * out_heads).sum(-1, keepdim=True).neg_()
        grads = _favor_backward(tuple(saved), grad_num, grad_den.view(batch * heads, seq, 1))
        grad_qkv = torch.empty(batch, seq, 3, heads, d // heads, dtype=grad.dtype, device=grad.device)
        for i, g in enumerate(grads):
            grad_qkv[:, :, i].copy_(g.view(batch, heads, seq, -1).transpose(1, 2))
        return grad_qkv.view(batch, seq, 3 * d), None, None, None


def _packed_favor_forward(qkv: Tensor, projection: Tensor, n_heads: int, eps: float, keep: bool):
    """The forward of :class:`_PackedFavorAttention`: (B, S, d) output and (``keep``) the saved tensors."""
    batch, seq, three_d = qkv.shape
    d = three_d // 3
    head_dim = d // n_heads
    # (3, B*H, S, hd): each head of each sample a tiny (S x hd) matrix
    packed = qkv.view(batch, seq, 3, n_heads, head_dim).permute(2, 0, 3, 1, 4).reshape(3, -1, seq, head_dim)
    num, den, saved = _favor_forward(packed[0], packed[1], packed[2], projection, eps, keep)
    out = torch.empty(batch, seq, n_heads, head_dim, dtype=qkv.dtype, device=qkv.device)
    torch.div(num.view(batch, n_heads, seq, head_dim), den.view(batch, n_heads, seq, 1), out=out.transpose(1, 2))
    return out.view(batch, seq, d), (*saved, den) if keep else None


def favor_attention(q: Tensor, k: Tensor, v: Tensor, projection: Tensor, *, eps: float = 1e-6) -> Tensor:
    """Bidirectional FAVOR+ attention, linear in sequence length.

    ``q``, ``k``: (..., heads, seq, head_dim); ``v``: (..., heads, seq, dv);
    ``projection``: (m, head_dim), shared by all heads; ``eps`` as in
    :func:`positive_random_features`. Approximates
    ``softmax(q k^T / sqrt(head_dim)) v`` as ``D^-1 phi(Q) (phi(K)^T V)``, forming a seq x seq matrix
    (of random-feature products, not softmax scores) only when that is the cheaper association.
    """
    seq_q, seq_k = q.shape[-2], k.shape[-2]
    if not (q.numel() and k.numel() and _fast_path(seq_q, seq_k, v.shape[-1], projection)):
        return _favor_attention_reference(q, k, v, projection, eps=eps)
    # Few tokens (the RL actor's case): (phi(Q) phi(K)^T) V, the same estimator associated the
    # other way and cheaper while seq < m, on the leading dims folded into one batch dim.
    lead = q.shape[:-2]
    q3 = q.reshape(-1, seq_q, q.shape[-1])
    k3 = k.reshape(-1, seq_k, k.shape[-1])
    v3 = v.reshape(-1, seq_k, v.shape[-1])
    if torch.is_grad_enabled() and (q.requires_grad or k.requires_grad or v.requires_grad):
        out = _FavorAttention.apply(q3, k3, v3, projection, eps)
    else:
        num, den, _ = _favor_forward(q3, k3, v3, projection, eps, keep=False)
        out = num.div_(den)
    return out.view(*lead, seq_q, v.shape[-1])


def _fast_path(seq_q: int, seq_k: int, dv: int, projection: Tensor) -> bool:
    """Whether :func:`favor_attention` takes the hand-written kernels: where the quadratic
    association is the cheaper one and the projection is a constant (as the buffer of
    :class:`MultiHeadAttention` is).

    They compute the function of :func:`_favor_attention_reference` and the gradient autograd
    takes of it (stabilisers detached), up to float rounding: the features drop the common factor
    1/sqrt(m) of positive_random_features ((exp(a - c) + eps) / sqrt(m) becomes exp(a - c) + eps;
    the sqrt(m) of phi(Q) and of phi(K) cancel between numerator and denominator), exp(a - c) is
    taken as exp2(log2(e) (a - c)), D as the row sums of phi(Q) phi(K)^T, and the backward is
    written out (:func:`_favor_backward`) instead of recorded op by op.
    """
    return _quadratic_is_cheaper(seq_q, seq_k, projection.shape[0], dv) and not projection.requires_grad


def _favor_attention_reference(q: Tensor, k: Tensor, v: Tensor, projection: Tensor, *, eps: float = 1e-6) -> Tensor:
    """:func:`favor_attention` written with autograd-tracked ops: long sequences (the linear
    association), a projection that requires grad, and the reference the fast path is tested against."""
    scale = q.shape[-1] ** -0.25  # split 1/sqrt(d) symmetrically between q and k
    q_feat = positive_random_features(q * scale, projection, is_query=True, eps=eps)
    k_feat = positive_random_features(k * scale, projection, is_query=False, eps=eps)
    # Appending a ones column to V yields numerator phi(Q)(phi(K)^T V) and denominator
    # phi(Q)(phi(K)^T 1) from the same two matmuls, with no extra (..., seq, m) tensor.
    v1 = torch.cat([v, torch.ones_like(v[..., :1])], dim=-1)
    seq_q, seq_k, m, dv1 = q_feat.shape[-2], k_feat.shape[-2], q_feat.shape[-1], v1.shape[-1]
    if _quadratic_is_cheaper(seq_q, seq_k, m, dv1 - 1):
        # Few tokens: (phi(Q) phi(K)^T) V is the same estimator associated the other way.
        out1 = (q_feat @ k_feat.transpose(-2, -1)) @ v1
    else:
        out1 = q_feat @ (k_feat.transpose(-2, -1) @ v1)  # linear in seq: (..., m, dv + 1) first
    numerator, denominator = out1[..., :-1], out1[..., -1:]
    # With eps > 0 features are >= eps/sqrt(m), so this is positive in exact arithmetic; the clamp
    # guards eps = 0 and underflow in low precision.
    tiny = torch.finfo(denominator.dtype).tiny
    return numerator / denominator.clamp_min(tiny)


class MultiHeadAttention(nn.Module):
    """Multi-head self-attention with FAVOR+ (``kernel="favor"``) or exact softmax attention.

    Input and output: (..., seq, d_model) with any number of leading dims (including none).
    With ``kernel="favor"`` the random projection is the persistent buffer ``projection``
    of shape (n_features, head_dim), shared across heads.
    """

    projection: Tensor | None

    def __init__(self, d_model: int, n_heads: int, *, kernel: str = "favor", n_features: int = 64):
        super().__init__()
        if kernel not in _KERNELS:
            raise ValueError(f"kernel must be one of {_KERNELS}, got kernel={kernel!r}")
        if n_heads < 1 or d_model < 1:
            raise ValueError(f"d_model and n_heads must be >= 1, got {d_model=}, {n_heads=}")
        if d_model % n_heads != 0:
            raise ValueError(f"d_model must be divisible by n_heads, got d_model={d_model}, n_heads={n_heads}")
        if n_features < 1:
            raise ValueError(f"n_features must be >= 1, got n_features={n_features}")
        self.d_model = d_model
        self.n_heads = n_heads
        self.head_dim = d_model // n_heads
        self.kernel = kernel
        self.n_features = n_features
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.out = nn.Linear(d_model, d_model)
        if kernel == "favor":
            self.register_buffer("projection", orthogonal_gaussian_projection(n_features, self.head_dim))
        else:
            self.register_buffer("projection", None)

    @torch.no_grad()
    def redraw_features(self, generator: torch.Generator | None = None) -> None:
        """Draw a fresh projection and write it into the existing buffer in place.

        In place (``copy_``) rather than reassignment because other modules (e.g. a loss
        module's or a collector's copy of the policy) may share this very storage and must
        keep seeing the same features.
        """
        if self.projection is None:
            raise RuntimeError("redraw_features needs kernel='favor', this module uses 'softmax'")
        new = orthogonal_gaussian_projection(
            self.n_features,
            self.head_dim,
            generator=generator,
            device=self.projection.device,
            dtype=self.projection.dtype,
        )
        self.projection.copy_(new)

    def forward(self, x: Tensor) -> Tensor:
        *lead, seq, d_model = x.shape
        if d_model != self.d_model:
            raise ValueError(f"expected last dim d_model={self.d_model}, got {d_model}")
        # Fold all leading dims into one batch dim so both kernels see (B, H, S, hd); an explicit
        # size (not -1) keeps empty batches working.
        batch = math.prod(lead)
        qkv = self.qkv(x.reshape(batch, seq, d_model))
        fast = self.projection is not None and batch * seq > 0
        if fast and _fast_path(seq, seq, self.head_dim, self.projection):
            # favor_attention's fast path on the packed projections, without the head transposes
            if torch.is_grad_enabled() and qkv.requires_grad:
                attn = _PackedFavorAttention.apply(qkv, self.projection, self.n_heads, _EPS)
            else:
                attn = _packed_favor_forward(qkv, self.projection, self.n_heads, _EPS, keep=False)[0]
            return self.out(attn).reshape(*lead, seq, d_model)
        qkv = qkv.view(batch, seq, 3, self.n_heads, self.head_dim).permute(2, 0, 3, 1, 4)
        q, k, v = qkv.unbind(0)
        if self.projection is not None:
            attn = favor_attention(q, k, v, self.projection)
        else:
            attn = F.scaled_dot_product_attention(q, k, v)
        attn = attn.transpose(1, 2).reshape(batch, seq, d_model)
        return self.out(attn).reshape(*lead, seq, d_model)

    def extra_repr(self) -> str:
        extra = f", n_features={self.n_features}" if self.kernel == "favor" else ""
        return f"d_model={self.d_model}, n_heads={self.n_heads}, kernel={self.kernel!r}{extra}"


class _Block(nn.Module):
    """Pre-LayerNorm transformer block: x + Attn(LN(x)), then x + FFN(LN(x))."""

    def __init__(self, d_model: int, n_heads: int, kernel: str, n_features: int, ffn_mult: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(d_model)
        self.attn = MultiHeadAttention(d_model, n_heads, kernel=kernel, n_features=n_features)
        self.norm2 = nn.LayerNorm(d_model)
        self.ffn = nn.Sequential(
            nn.Linear(d_model, ffn_mult * d_model),
            nn.GELU(),
            nn.Linear(ffn_mult * d_model, d_model),
        )

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.ffn(self.norm2(x))


class PerformerEncoder(nn.Module):
    """Set/sequence encoder: tokens (..., seq, token_dim) -> pooled features (..., d_model).

    Linear token embedding, ``n_layers`` pre-LN attention blocks, final LayerNorm, mean over
    tokens. Leading batch dims are arbitrary (none, (B,), (T, B), ...).
    """

    def __init__(
        self,
        token_dim: int,
        d_model: int = 64,
        n_heads: int = 4,
        n_layers: int = 1,
        *,
        kernel: str = "favor",
        n_features: int = 64,
        ffn_mult: int = 2,
    ):
        super().__init__()
        if token_dim < 1:
            raise ValueError(f"token_dim must be >= 1, got token_dim={token_dim}")
        if n_layers < 0:
            raise ValueError(f"n_layers must be >= 0, got n_layers={n_layers}")
        if ffn_mult < 1:
            raise ValueError(f"ffn_mult must be >= 1, got ffn_mult={ffn_mult}")
        self.token_dim = token_dim
        self.out_features = d_model
        self.embed = nn.Linear(token_dim, d_model)
        self.blocks = nn.ModuleList(_Block(d_model, n_heads, kernel, n_features, ffn_mult) for _ in range(n_layers))
        self.norm = nn.LayerNorm(d_model)

    def encode(self, tokens: Tensor) -> Tensor:
        """Per-token outputs (..., seq, d_model), before pooling."""
        if tokens.dim() < 2 or tokens.shape[-1] != self.token_dim:
            raise ValueError(f"expected tokens of shape (..., seq, {self.token_dim}), got {tuple(tokens.shape)}")
        x = self.embed(tokens)
        for block in self.blocks:
            x = block(x)
        return self.norm(x)

    def forward(self, tokens: Tensor) -> Tensor:
        return self.encode(tokens).mean(dim=-2)


def redraw_favor_features(module: nn.Module, generator: torch.Generator | None = None) -> int:
    """Redraw, in place, the projection of every FAVOR+ attention inside ``module``.

    Softmax-kernel attentions are skipped. Returns the number of modules redrawn.
    """
    count = 0
    for sub in module.modules():
        if isinstance(sub, MultiHeadAttention) and sub.kernel == "favor":
            sub.redraw_features(generator)
            count += 1
    return count


class FeatureRedraw:
    """The FAVOR+ redraw schedule (Choromanski et al. 2021, §4.2): every ``every`` gradient
    updates, redraw the random features of ``module``'s FAVOR+ attentions in place (the
    collector's policy is that very module); ``every`` = 0 or None never redraws."""

    def __init__(self, module: nn.Module, every: int | None):
        self.module, self.every = module, every

    def after_update(self, updates: int) -> None:
        """Called once per gradient update with the count of updates so far."""
        if self.every and updates % self.every == 0:
            redraw_favor_features(self.module)
