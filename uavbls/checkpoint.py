"""Checkpoints: tensors and plain containers only, written atomically, loaded with ``weights_only=True``."""

from __future__ import annotations

import os
import pickle
import shutil
from pathlib import Path
from typing import Any

import torch

FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used; the message says which file and why."""


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` through a temporary file and an atomic rename, so a crash
    mid-write leaves the previous checkpoint intact."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save({"format_version": FORMAT_VERSION, **state}, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint without running any code it might carry."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as error:
        code = next((line.strip() for line in str(error).splitlines() if "GLOBAL" in line), None)
        if code is None:
            raise CheckpointError(
                f"{path} is not a readable checkpoint (corrupt, truncated, or not a torch tensor file)"
            ) from None
        raise CheckpointError(
            f"{path} was refused: it references code ({code}); checkpoints may hold only tensors and plain "
            "containers, and nothing from this file was run"
        ) from None
    except (RuntimeError, EOFError, OSError) as error:
        raise CheckpointError(f"{path} is not a readable checkpoint: {str(error).splitlines()[0]}") from None
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path} is not a uavbls checkpoint (format_version {FORMAT_VERSION} expected)")
    return state


def rng_state(env_generator: torch.Generator) -> dict[str, Any]:
    """Every random stream a training run draws from, as tensors (safe to load with weights_only)."""
    import numpy as np

    _, keys, pos, has_gauss, cached = np.random.get_state(legacy=True)
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy_keys": torch.from_numpy(np.asarray(keys).astype(np.int64)),
        "numpy_pos": int(pos),
        "numpy_has_gauss": int(has_gauss),
        "numpy_cached_gaussian": float(cached),
        "env": env_generator.get_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict[str, Any], env_generator: torch.Generator) -> None:
    import numpy as np

    torch.set_rng_state(state["torch"])
    keys = state["numpy_keys"].numpy().astype(np.uint32)
    np.random.set_state(("MT19937", keys, state["numpy_pos"], state["numpy_has_gauss"], state["numpy_cached_gaussian"]))
    env_generator.set_state(state["env"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_replay(buffer, directory: Path) -> None:
    """Write the buffer's filled transitions (TensorDict memmap), its sampler (PER priorities) and
    writer (cursor) with memmaps and JSON, swapping the directory in whole so a crash never
    leaves a half-written copy. Only the filled part of the storage is written, not its capacity."""
    directory = Path(directory)
    tmp = directory.with_name(f".{directory.name}.tmp")
    old = directory.with_name(f".{directory.name}.old")
    for leftover in (tmp, old):
        if leftover.exists():
            shutil.rmtree(leftover)
    tmp.mkdir(parents=True)
    filled = len(buffer)
    if filled:
        buffer.storage._storage[:filled].memmap(tmp / "storage")
    for part in ("sampler", "writer"):
        (tmp / part).mkdir()
        getattr(buffer, part).dumps(tmp / part)
    if directory.exists():
        os.replace(directory, old)
    os.replace(tmp, directory)
    if old.exists():
        shutil.rmtree(old)


def load_replay(buffer, directory: Path) -> None:
    """Inverse of :func:`save_replay`. Reads memmaps and JSON only: TorchRL's whole-buffer
    ``loads`` also unpickles a file, which a shared checkpoint must never be trusted with."""
    from tensordict import TensorDict

    directory = Path(directory)
    try:
        if (directory / "storage").exists():
            transitions = TensorDict.load_memmap(directory / "storage")
            buffer.storage.set(torch.arange(transitions.shape[0]), transitions.clone())
        for part in ("sampler", "writer"):
            getattr(buffer, part).loads(directory / part)
    except (OSError, ValueError, KeyError, RuntimeError) as error:
        raise CheckpointError(
            f"the replay buffer in {directory} cannot be restored: {str(error).splitlines()[0]}"
        ) from None
