"""Prioritized replay (PER) that survives a TorchRL build whose compiled sum-tree does not load.

TorchRL's :class:`~torchrl.data.PrioritizedSampler` keeps its priorities in C++ sum/min segment
trees from ``torchrl._torchrl``. That extension only loads with the torch it was built against
(torchrl 0.14.x ↔ torch 2.14.x); on a mismatched install ``from torchrl._torchrl import ...``
raises ``ImportError`` inside TorchRL, the tree classes become ``None`` and every
``PrioritizedSampler`` construction raises ``RuntimeError("SumSegmentTreeFp32 is not available")``.

This module provides

* :class:`TorchPrioritizedSampler` — a drop-in :class:`~torchrl.data.PrioritizedSampler`
  subclass that keeps the priorities in a plain torch tensor and samples by inverse CDF
  (``torch.searchsorted`` on a float64 ``cumsum``). For the same priorities it gives the same
  sampling probabilities and the same importance weights as TorchRL's sampler; it costs O(N) per
  ``sample()`` call (N = buffer capacity) instead of O(log N) per drawn item.
* :func:`compiled_sum_tree_available` — whether TorchRL's compiled trees load *and* work.
* :func:`make_prioritized_sampler` — TorchRL's sampler when it works, ours otherwise (one warning).
* :func:`make_replay_buffer_with_sampler` — the buffer recipe below.

TorchRL's PER, as reproduced here (``n = len(storage)``, ``p_i`` the raw priority, e.g. ``|δ_i|``):

* stored value ``v_i = (p_i + eps) ** alpha`` (in ``dtype``, float32 by default);
* sampling probability ``P(i) = v_i / Σ_{j<n} v_j``;
* importance weight ``w_i = (v_i / min_{j<n} v_j) ** (-beta)``, which equals
  ``(n·P(i))**(-beta) / max_j (n·P(j))**(-beta)``: the PER weights normalised by their maximum
  over the *whole buffer* (not over the batch), so the rarest item has weight 1 and all ``w ≤ 1``;
* a new item (``add``/``extend``/an overwrite by the writer) gets the current raw max priority
  (1.0 while no priority was ever set) via ``mark_update``; with
  ``max_priority_within_buffer=True`` the max is the max of the items still in the buffer,
  otherwise the max seen since construction.

Which buffer to wrap it with
----------------------------
:class:`~torchrl.data.TensorDictPrioritizedReplayBuffer` cannot take a sampler (it always builds
TorchRL's own ``PrioritizedSampler``). With ``sync=True`` (its default) it *is* a
:class:`~torchrl.data.TensorDictReplayBuffer` holding a ``PrioritizedSampler``, so build that
directly — for either backend::

    sampler = make_prioritized_sampler(capacity, alpha, beta, eps)
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity, device=device),
        sampler=sampler,
        priority_key="td_error",
        batch_size=batch_size,
    )
    sample = rb.sample()                  # has "index" and "priority_weight"
    sample["td_error"] = td_error         # |δ|, shape [batch]
    rb.update_tensordict_priority(sample)

``update_tensordict_priority`` only acts when ``isinstance(rb.sampler, PrioritizedSampler)``,
which is why :class:`TorchPrioritizedSampler` subclasses TorchRL's class.
:func:`make_replay_buffer_with_sampler` builds exactly this buffer.
"""

from __future__ import annotations

import importlib
import json
import warnings
from copy import deepcopy
from pathlib import Path
from typing import Any

import torch
from tensordict import MemoryMappedTensor
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import PrioritizedSampler, Sampler
from torchrl.data.replay_buffers.storages import Storage

__all__ = [
    "TorchPrioritizedSampler",
    "compiled_sum_tree_available",
    "make_prioritized_sampler",
    "make_replay_buffer_with_sampler",
]

_EMPTY_STORAGE_ERROR = "Cannot sample from an empty storage."
_CPU_TREES = ("SumSegmentTreeFp32", "MinSegmentTreeFp32", "SumSegmentTreeFp64", "MinSegmentTreeFp64")
_CUDA_TREES = tuple("Cuda" + name for name in _CPU_TREES)
_FIX_HINT = (
    "To get the compiled sum-tree back, install versions built for each other: "
    "pip install 'torch==2.14.*' 'torchrl==0.14.*' 'tensordict==0.14.*'"
)

# One fallback warning per process (make_prioritized_sampler, backend="auto").
_FALLBACK_WARNED = False


def _normalise_device(device: torch.device | str | None) -> torch.device | None:
    if device is None:
        return None
    device = torch.device(device)
    if device.type == "cuda" and device.index is None and torch.cuda.is_available():
        device = torch.device("cuda", torch.cuda.current_device())
    return device


class TorchPrioritizedSampler(PrioritizedSampler):
    """TorchRL's :class:`~torchrl.data.PrioritizedSampler` with the priorities in a torch tensor.

    Same constructor and semantics as TorchRL's sampler (see the module docstring for the
    formulas), but no compiled extension: ``(p + eps) ** alpha`` lives in a ``[max_capacity]``
    tensor of ``dtype`` (float32 by default, like TorchRL's Fp32 tree, so the weights are
    bit-identical), the sums are taken in float64, and ``sample`` draws by inverse CDF on a
    float64 cumulative sum — O(N) per ``sample()`` call, N = ``max_capacity``.

    Args:
        max_capacity: maximum capacity of the buffer (the storage's ``max_size``).
        alpha: priority exponent α ≥ 0 (0 = uniform).
        beta: importance-sampling exponent β ≥ 0.
        eps: added to every priority before the exponent. Defaults to 1e-8.
        dtype: ``torch.float32`` (default) or ``torch.float64`` for the stored values.
        reduction: how the buffer reduces a multi-element priority per item
            ("max", "min", "median" or "mean").
        max_priority_within_buffer: new items get the max priority of the items still in
            the buffer (``True``) or the max seen since construction (``False``, default).
        device: where the priorities live. ``None`` (default): CPU, moved to the storage's
            device when that is a CUDA device (as TorchRL's sampler does).

    Differences from TorchRL's sampler, all benign:

    * randomness comes from torch (the buffer's ``generator`` if it has one, else the global
      torch RNG, so ``torch.manual_seed`` makes it reproducible); TorchRL draws from
      ``np.random`` when the buffer has no generator;
    * priorities of any floating dtype are accepted (TorchRL's float32 tree raises
      ``RuntimeError: expected scalar type Float but found Double`` for float64 ones);
    * moving to a CUDA storage's device keeps the priorities (TorchRL rebuilds empty trees,
      which only matters if priorities were set before the first write).

    Use it inside a :class:`~torchrl.data.TensorDictReplayBuffer` (see the module docstring);
    ``state_dict``/``load_state_dict`` hold plain tensors (``torch.load(weights_only=True)``
    works), and ``dumps``/``loads`` use TorchRL's on-disk format, so either sampler can read
    the other's ``dumps``.
    """

    # (raw max priority, its flat index) or None; stored by PrioritizedSampler's property.
    _max_priority: Any

    def __init__(
        self,
        max_capacity: int,
        alpha: float,
        beta: float,
        eps: float = 1e-8,
        dtype: torch.dtype = torch.float,
        reduction: str = "max",
        max_priority_within_buffer: bool = False,
        device: torch.device | str | None = None,
    ) -> None:
        # Not calling PrioritizedSampler.__init__: it builds the compiled trees (and logs
        # TorchRL's extension warning when they are missing).
        if alpha < 0:
            raise ValueError(f"alpha must be greater or equal than 0, got alpha={alpha}")
        if beta < 0:
            raise ValueError(f"beta must be greater or equal to 0, got beta={beta}")
        if int(max_capacity) < 1:
            raise ValueError(f"max_capacity must be >= 1, got {max_capacity}")
        self._max_capacity = int(max_capacity)
        self._alpha = alpha
        self._beta = beta
        self._eps = eps
        self.reduction = reduction
        self.dtype = dtype
        self._max_priority_within_buffer = max_priority_within_buffer
        self._device = _normalise_device(device)
        self._init()

    # ------------------------------------------------------------------ storage of priorities
    def _init(self) -> None:
        if self.dtype not in (torch.float32, torch.float64):
            raise NotImplementedError(f"dtype {self.dtype} not supported by {type(self).__name__}")
        device = self._device if self._device is not None else torch.device("cpu")
        # _priority[i] = (p_i + eps) ** alpha, 0 where never written (the sum-tree's identity);
        # _written marks the entries the min-tree would hold (its identity is +max).
        self._priority = torch.zeros(self._max_capacity, dtype=self.dtype, device=device)
        self._written = torch.zeros(self._max_capacity, dtype=torch.bool, device=device)
        self._max_priority = None

    @property
    def device(self) -> torch.device:
        return self._priority.device

    def _maybe_init_from_storage(self, storage: Storage | None) -> None:
        device = _normalise_device(self._tree_device_from_storage(storage))
        if device is not None and device != self.device:
            self._device = device
            self._priority = self._priority.to(device)
            self._written = self._written.to(device)

    def _tree_argmax(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self._priority.max(0)

    def _retransform_priority_trees(self, old_alpha: float, new_alpha: float) -> None:
        written = self._written & (self._priority > 0)
        if not bool(written.any()):
            return
        if old_alpha == 0:
            warnings.warn(
                "Changing alpha away from 0 on a prioritized sampler that already holds priorities "
                "cannot recover the raw priorities (alpha == 0 stores 1.0 for every written entry). "
                "Sampling stays uniform for those entries until their priority is next updated, so "
                "annealing away from exactly 0 is approximate.",
                stacklevel=3,
            )
            return
        raw = (self._priority[written].double() ** (1.0 / old_alpha) - self._eps).clamp_min(0)
        self._priority[written] = ((raw + self._eps) ** new_alpha).to(self.dtype)

    # ------------------------------------------------------------------ probabilities, weights
    def _sums(self, length: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(float64 cumsum of the first ``length`` values, their sum, their min over written)."""
        values = self._priority[:length]
        cumsum = values.double().cumsum(0)  # (faster than cumsum(dtype=float64) on CPU)
        p_min = torch.where(self._written[:length], values, torch.finfo(self.dtype).max).min()
        return cumsum, cumsum[-1], p_min

    def probabilities(self, length: int | None = None) -> torch.Tensor:
        """Exact sampling probabilities P(i) (float64) of the first ``length`` items (default: all)."""
        length = self._max_capacity if length is None else int(length)
        values = self._priority[:length].double()
        return values / values.sum()

    def importance_weights(self, index: torch.Tensor, length: int) -> torch.Tensor:
        """The ``priority_weight`` TorchRL returns for ``index`` when the storage holds ``length`` items."""
        _, _, p_min = self._sums(int(length))
        index = torch.as_tensor(index, dtype=torch.long, device=self.device)
        return self._weights(self._priority[index], p_min)

    def _weights(self, values: torch.Tensor, p_min: torch.Tensor) -> torch.Tensor:
        # Same expression and dtypes as TorchRL (tree value / python-float min), hence same bits.
        if values.device.type == "cpu":
            return torch.pow(values / float(p_min), -self._beta)
        return torch.pow(values / p_min, -self._beta)

    def _uniform(self, batch_size: int) -> torch.Tensor:
        rng = self._rng
        if rng is None:
            return torch.rand(batch_size, dtype=torch.float64, device=self.device)
        return torch.rand(batch_size, dtype=torch.float64, device=rng.device, generator=rng).to(self.device)

    def sample(self, storage: Storage, batch_size: int) -> tuple[Any, dict]:
        self._maybe_init_from_storage(storage)
        length = len(storage)
        if length == 0:
            raise RuntimeError(_EMPTY_STORAGE_ERROR)
        cumsum, p_sum, p_min = self._sums(length)
        if self.device.type == "cpu":  # like TorchRL, no host sync on CUDA
            if p_sum <= 0:
                raise RuntimeError("non-positive p_sum")
            if p_min <= 0:
                raise RuntimeError("non-positive p_min")
        mass = self._uniform(batch_size) * p_sum
        # First i with cumsum[i] > mass: P(i) = v_i / p_sum, and zero entries are never hit.
        index = torch.searchsorted(cumsum, mass, right=True).clamp_max_(length - 1)
        # mass rounded up to p_sum can only land on the clamp: step back over trailing zeros
        # (TorchRL walks back over zero-weight entries the same way).
        index = torch.searchsorted(cumsum, cumsum[index], right=False)
        weight = self._weights(self._priority[index], p_min)
        if storage.ndim > 1:
            return torch.unravel_index(index, tuple(storage.shape)), {"priority_weight": weight}
        return index, {"priority_weight": weight}

    # ------------------------------------------------------------------ updates
    @torch.no_grad()
    def update_priority(
        self,
        index: int | torch.Tensor,
        priority: float | torch.Tensor,
        *,
        storage: Storage | None = None,
    ) -> None:
        """Sets the raw priority of the items at ``index`` (``-1`` entries are skipped).

        Mirrors TorchRL: tracks the raw max priority (for new items), stores
        ``(priority + eps) ** alpha``; with repeated indices the last value wins.
        """
        self._maybe_init_from_storage(storage)
        device = self.device
        priority = torch.as_tensor(priority, device=device).detach()
        idx = torch.as_tensor(index, dtype=torch.long, device=device)
        if priority.numel() > 1 and priority.shape != idx.shape:
            try:
                priority = priority.reshape(idx.shape[:1])
            except Exception as err:
                raise RuntimeError(
                    "priority should be a number or an iterable of the same "
                    f"length as index. Got priority of shape {priority.shape} and index "
                    f"{idx.shape}."
                ) from err
        elif priority.numel() <= 1:
            priority = priority.squeeze()
        if idx.ndim == 0:
            idx = idx.view(1)
            if priority.ndim == 0:
                priority = priority.view(1)
        if idx.ndim > 1:
            if storage is None:
                raise RuntimeError(
                    "storage should be provided to Sampler.update_priority when the storage has more "
                    "than one dimension."
                )
            shape = tuple(storage.shape)
            multipliers = torch.ones(idx.shape[-1], dtype=torch.long, device=device)
            for dim in range(idx.shape[-1] - 2, -1, -1):
                multipliers[dim] = multipliers[dim + 1] * shape[dim + 1]
            valid_rows = (idx >= 0).all(-1)
            idx = torch.where(valid_rows, (idx * multipliers).sum(-1), -1)
        valid = idx >= 0
        if not bool(valid.all()):
            # MaxValueWriter marks the items it does not keep with -1.
            idx = idx[valid]
            if priority.ndim:
                priority = priority[valid]
        if idx.numel() == 0:
            return
        if bool((idx >= self._max_capacity).any()):
            raise IndexError(f"index out of range for a sampler of max_capacity={self._max_capacity}")

        max_p, max_p_idx = priority.max(dim=0)
        cur_max_priority, cur_max_priority_index = self._max_priority
        if cur_max_priority is None or bool(max_p > cur_max_priority):
            cur_max_priority, cur_max_priority_index = self._max_priority = (max_p, idx[max_p_idx])

        value = torch.pow(priority + self._eps, self._alpha).to(self.dtype)
        if value.ndim and idx.numel() > 1:
            # TorchRL writes one index after the other: the last value of a repeated index wins.
            unique, inverse = torch.unique(idx, return_inverse=True)
            position = torch.arange(idx.numel(), device=device)
            last = torch.zeros_like(unique).scatter_reduce_(0, inverse, position, "amax", include_self=False)
            idx, value = unique, value[last]
        self._priority[idx] = value
        self._written[idx] = True

        if self._max_priority_within_buffer and cur_max_priority_index is not None:
            if self._alpha == 0:
                # (p + eps) ** 0 == 1 everywhere: the raw max cannot be read back (as in TorchRL).
                return
            if bool((idx == torch.as_tensor(cur_max_priority_index, device=device)).any()):
                maxval, maxidx = self._tree_argmax()
                maxval = (maxval ** (1.0 / self._alpha) - self._eps).clamp_min(0)
                self._max_priority = (maxval, maxidx)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {
            "_schema_version": self._STATE_SCHEMA_VERSION,
            "_alpha": self._alpha,
            "_beta": self._beta,
            "_eps": self._eps,
            "_max_priority": deepcopy(self._max_priority),
            "_priority": self._priority.clone(),
            "_written": self._written.clone(),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Loads our ``state_dict`` or TorchRL's (whose ``_sum_tree``/``_min_tree`` are compiled trees)."""
        version = state_dict.get("_schema_version", 0)
        if "_priority" in state_dict:
            priority = torch.as_tensor(state_dict["_priority"])
            written = torch.as_tensor(state_dict["_written"], dtype=torch.bool)
        elif "_sum_tree" in state_dict:
            everything = torch.arange(self._max_capacity)
            priority = torch.as_tensor(state_dict["_sum_tree"][everything])
            written = torch.as_tensor(state_dict["_min_tree"][everything]) < torch.finfo(torch.float32).max
        else:
            raise KeyError("not a prioritized-sampler state_dict: no '_priority' (or '_sum_tree') entry")
        if priority.shape != (self._max_capacity,):
            raise RuntimeError(
                f"state_dict holds {tuple(priority.shape)} priorities, this sampler has max_capacity={self._max_capacity}"
            )
        self._alpha = state_dict["_alpha"]
        self._beta = state_dict["_beta"]
        self._eps = state_dict["_eps"]
        max_priority = deepcopy(state_dict["_max_priority"])
        self._max_priority = None if max_priority is None or max_priority[0] is None else max_priority
        self._priority = priority.to(device=self.device, dtype=self.dtype).clone()
        self._written = written.to(self.device).clone()
        if version < 1 and self._max_priority_within_buffer and self._max_priority[0] is not None:
            self._recompute_max_priority_from_tree()

    def dumps(self, path: str | Path) -> None:
        """Writes TorchRL's format: ``sumtree.memmap``, ``mintree.memmap`` (float64) and JSON metadata."""
        path = Path(path).absolute()
        path.mkdir(exist_ok=True)
        unwritten = torch.finfo(self.dtype).max  # the min-tree's identity element
        trees = {
            "sumtree.memmap": self._priority.double().cpu(),
            "mintree.memmap": torch.where(self._written, self._priority, unwritten).double().cpu(),
        }
        for name, values in trees.items():
            try:
                mm = MemoryMappedTensor.from_filename(
                    shape=(self._max_capacity,), dtype=torch.float64, filename=path / name
                )
            except FileNotFoundError:
                mm = MemoryMappedTensor.empty((self._max_capacity,), dtype=torch.float64, filename=path / name)
            mm.copy_(values)
        max_p, max_idx = self._max_priority
        metadata = {
            "_alpha": float(self._alpha),
            "_beta": float(self._beta),
            "_eps": float(self._eps),
            "_max_priority": None if max_p is None else [float(max_p), float(max_idx)],
            "_max_capacity": float(self._max_capacity),
            "_schema_version": self._STATE_SCHEMA_VERSION,
        }
        with open(path / "sampler_metadata.json", "w") as file:
            json.dump(metadata, file)

    def loads(self, path: str | Path) -> None:
        """Reads what :meth:`dumps` (ours or TorchRL's ``PrioritizedSampler.dumps``) wrote."""
        path = Path(path).absolute()
        with open(path / "sampler_metadata.json") as file:
            metadata = json.load(file)
        if metadata["_max_capacity"] != self._max_capacity:
            raise RuntimeError(
                f"max capacity of loaded metadata ({metadata['_max_capacity']}) differs from "
                f"self._max_capacity ({self._max_capacity})."
            )
        trees = {
            name: MemoryMappedTensor.from_filename(
                shape=(self._max_capacity,), dtype=torch.float64, filename=path / name
            ).clone()
            for name in ("sumtree.memmap", "mintree.memmap")
        }
        self._alpha = metadata["_alpha"]
        self._beta = metadata["_beta"]
        self._eps = metadata["_eps"]
        max_priority = metadata["_max_priority"]
        if max_priority is None or max_priority[0] is None:
            self._max_priority = None
        else:
            self._max_priority = (torch.tensor(max_priority[0], device=self.device), int(max_priority[1]))
        self._priority = trees["sumtree.memmap"].to(device=self.device, dtype=self.dtype)
        self._written = (trees["mintree.memmap"] < torch.finfo(torch.float32).max).to(self.device)
        if (
            metadata.get("_schema_version", 0) < 1
            and self._max_priority_within_buffer
            and self._max_priority[0] is not None
        ):
            self._recompute_max_priority_from_tree()


# ---------------------------------------------------------------------- backend selection
def _extension_import_error() -> str:
    try:
        importlib.import_module("torchrl._torchrl")
    except Exception as err:  # ImportError, OSError (undefined symbol, wrong ABI), ...
        return f"{type(err).__name__}: {err}"
    return "the module imports now, but TorchRL's own import of it failed"


def _compiled_sum_tree_error(device: torch.device | str | None = None) -> str | None:
    """Why TorchRL's compiled trees cannot be used (``None`` when they load and work)."""
    try:
        from torchrl.data.replay_buffers.samplers import prioritized as trl

        missing = [name for name in _CPU_TREES if getattr(trl, name, None) is None]
        if missing:
            return f"torchrl._torchrl did not load ({_extension_import_error()}); missing: {', '.join(missing)}"
        for name in _CPU_TREES:
            tree = getattr(trl, name)(4)
            dtype = torch.float32 if name.endswith("Fp32") else torch.float64
            tree[torch.tensor([0, 1, 2])] = torch.tensor([1.0, 2.0, 4.0], dtype=dtype)
            expected = 7.0 if name.startswith("Sum") else 1.0
            if tree.query(0, 3) != expected:
                return f"torchrl._torchrl.{name} returned wrong results"
            if name.startswith("Sum"):
                found = torch.as_tensor(tree.scan_lower_bound(torch.tensor([0.5, 2.5, 6.5], dtype=dtype)))
                if found.tolist() != [0, 1, 2]:
                    return f"torchrl._torchrl.{name}.scan_lower_bound returned wrong results"
        cuda = _normalise_device(device)
        if cuda is not None and cuda.type == "cuda":
            missing = [name for name in _CUDA_TREES if getattr(trl, name, None) is None]
            if missing:
                return f"this TorchRL build has no CUDA segment trees; missing: {', '.join(missing)}"
            for name in _CUDA_TREES:
                getattr(trl, name)(4, cuda)
    except (ImportError, OSError, RuntimeError, AttributeError, TypeError, ValueError) as err:
        return f"{type(err).__name__}: {err}"
    return None


def compiled_sum_tree_available(device: torch.device | str | None = None) -> bool:
    """True iff TorchRL's compiled sum/min segment trees load and work.

    Builds each CPU tree TorchRL's ``PrioritizedSampler`` needs (Fp32/Fp64, sum and min) and
    checks an update, a range query and a prefix-sum search. With a CUDA ``device`` it also
    requires TorchRL's CUDA trees. Not cached: cheap, and it sees monkeypatching in tests.
    """
    return _compiled_sum_tree_error(device) is None


def _versions() -> str:
    import torchrl

    return f"torch {torch.__version__}, torchrl {getattr(torchrl, '__version__', '?')}"


def make_prioritized_sampler(
    max_capacity: int,
    alpha: float,
    beta: float,
    eps: float = 1e-8,
    *,
    backend: str = "auto",
    dtype: torch.dtype = torch.float,
    reduction: str = "max",
    max_priority_within_buffer: bool = False,
    device: torch.device | str | None = None,
) -> Sampler:
    """A PER sampler: TorchRL's compiled one when it works, :class:`TorchPrioritizedSampler` otherwise.

    Args:
        max_capacity, alpha, beta, eps, dtype, reduction, max_priority_within_buffer:
            as for :class:`~torchrl.data.PrioritizedSampler`.
        backend: ``"torchrl"`` (TorchRL's sampler; ``RuntimeError`` if its compiled sum-tree
            cannot be loaded), ``"torch"`` (ours, silently) or ``"auto"`` (TorchRL's if available,
            else ours with one ``RuntimeWarning`` per process).
        device: where the priorities live; ``None`` follows the storage (CUDA storage → CUDA).
            TorchRL's sampler is pinned to CPU trees when this TorchRL build has no CUDA trees
            (otherwise it raises on the first write to a CUDA storage).
    """
    kwargs: dict[str, Any] = {
        "dtype": dtype,
        "reduction": reduction,
        "max_priority_within_buffer": max_priority_within_buffer,
    }
    if backend == "torch":
        return TorchPrioritizedSampler(max_capacity, alpha, beta, eps, device=device, **kwargs)
    if backend not in ("auto", "torchrl"):
        raise ValueError(f"backend must be 'auto', 'torchrl' or 'torch', got {backend!r}")
    error = _compiled_sum_tree_error()
    if error is None:
        sampler_device = device
        if _compiled_sum_tree_error("cuda") is not None:
            # CPU-only extension: keep the trees on the CPU even for a CUDA storage.
            sampler_device = "cpu"
        return PrioritizedSampler(max_capacity, alpha, beta, eps, device=sampler_device, **kwargs)
    if backend == "torchrl":
        raise RuntimeError(
            f"backend='torchrl' was requested, but TorchRL's compiled sum-tree cannot be loaded ({_versions()}): "
            f"{error}. {_FIX_HINT}; or use backend='auto'/'torch' for the plain-torch sampler."
        )
    global _FALLBACK_WARNED
    if not _FALLBACK_WARNED:
        _FALLBACK_WARNED = True
        warnings.warn(
            f"TorchRL's compiled sum-tree (torchrl._torchrl) could not be loaded ({_versions()}): {error}. "
            "Prioritized replay falls back to uavbls.replay_sampler.TorchPrioritizedSampler, written in plain "
            "torch: same sampling probabilities and importance weights, but O(N) per sample() call "
            f"(N = buffer capacity = {max_capacity}) instead of O(log N) per item. {_FIX_HINT}.",
            RuntimeWarning,
            stacklevel=2,
        )
    return TorchPrioritizedSampler(max_capacity, alpha, beta, eps, device=device, **kwargs)


def make_replay_buffer_with_sampler(
    sampler: Sampler,
    capacity: int,
    *,
    batch_size: int | None = None,
    device: torch.device | str = "cpu",
    priority_key: str = "td_error",
    generator: torch.Generator | None = None,
) -> TensorDictReplayBuffer:
    """``TensorDictReplayBuffer(LazyTensorStorage(capacity, device), sampler, priority_key, batch_size)``.

    What ``TensorDictPrioritizedReplayBuffer(sync=True)`` builds, with the sampler of your choice:
    ``sample()`` returns ``"index"`` and ``"priority_weight"``, and
    ``update_tensordict_priority(sample)`` reads ``sample[priority_key]`` into the sampler.
    """
    max_size = getattr(sampler, "max_size", capacity)
    if isinstance(sampler, PrioritizedSampler) and max_size < capacity:
        raise ValueError(f"sampler max_capacity ({max_size}) is smaller than the buffer capacity ({capacity})")
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity, device=device),
        sampler=sampler,
        priority_key=priority_key,
        batch_size=batch_size,
        generator=generator,
    )
