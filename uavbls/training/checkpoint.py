"""Checkpoints that load without running code, verify their bytes, and commit in one step.

A checkpoint ``<name>`` (``latest``, ``best``, ``diagnostic_nonfinite``) of a run is a folder
``checkpoints/<name>-<generation>/`` holding ``state.pt`` (networks, optimisers, counters, RNG
streams) and, for ``latest``, ``replay/`` (the replay buffer's transitions, writer cursor and PER
priorities). It exists only once its manifest ``checkpoints/<name>.json`` names it: the manifest
holds a SHA-256 digest of every file of the folder and the frame and update counters that tie the
agent to its buffer, and it is written last, by one atomic rename. A crash at any point of a save
therefore leaves the previous generation, complete and verifiable, in force.

Loading reads JSON, ``torch.load(weights_only=True)`` files and raw memmaps only: nothing can
unpickle code, and a file whose digest does not match its manifest is refused, by name.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import re
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from uavbls.config.validation import first_line

FORMAT_VERSION = 2
NAMES = ("latest", "best", "diagnostic_nonfinite")
_FOLDER = re.compile(r"(?P<name>[a-z_]+)-(?P<generation>\d{6})")


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used; the message says which file and why."""


def _no_crash(step: str) -> None:
    """Called after each step of :func:`save_checkpoint`; tests replace it to crash there."""


after_save_step: Callable[[str], None] = _no_crash


def manifest_path(checkpoint_dir: Path, name: str) -> Path:
    return Path(checkpoint_dir) / f"{name}.json"


def has_checkpoint(checkpoint_dir: Path, name: str = "latest") -> bool:
    return manifest_path(checkpoint_dir, name).exists()


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for chunk in iter(lambda: file.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file())


def _fsync_write(path: Path, text: str) -> None:
    with open(path, "w") as file:
        file.write(text)
        file.flush()
        os.fsync(file.fileno())


def _generations(checkpoint_dir: Path, name: str) -> list[tuple[int, Path]]:
    found = []
    for folder in checkpoint_dir.glob(f"{name}-*"):
        match = _FOLDER.fullmatch(folder.name)
        if match and match["name"] == name and folder.is_dir():
            found.append((int(match["generation"]), folder))
    return sorted(found)


def save_checkpoint(checkpoint_dir: Path, name: str, state: dict[str, Any], *, replay_buffer: Any = None) -> Path:
    """Write checkpoint ``name`` as a new generation and commit it; returns its manifest's path.

    ``state`` holds tensors and plain containers; ``state["agent"]["counters"]`` (frames,
    updates) go into the manifest. Older generations of ``name`` are removed after the commit.
    """
    if name not in NAMES:
        raise ValueError(f"checkpoint name must be one of {NAMES}, not {name!r}")
    checkpoint_dir = Path(checkpoint_dir)
    previous = _generations(checkpoint_dir, name)
    generation = previous[-1][0] + 1 if previous else 1
    folder = checkpoint_dir / f"{name}-{generation:06d}"
    if folder.exists():  # left by a save that crashed before its commit
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    torch.save({"format_version": FORMAT_VERSION, **state}, folder / "state.pt")
    after_save_step("state")
    if replay_buffer is not None:
        save_replay(replay_buffer, folder / "replay")
        after_save_step("replay")
    counters = state["agent"]["counters"]
    manifest = {
        "format_version": FORMAT_VERSION,
        "name": name,
        "generation": generation,
        "folder": folder.name,
        "frames": int(counters["frames"]),
        "updates": int(counters["updates"]),
        "replay_transitions": len(replay_buffer) if replay_buffer is not None else None,
        "files": {str(p.relative_to(folder)): _sha256(p) for p in _files(folder)},
    }
    path = manifest_path(checkpoint_dir, name)
    tmp = path.with_name(f".{path.name}.tmp")
    _fsync_write(tmp, json.dumps(manifest, indent=1))
    after_save_step("manifest_written")
    os.replace(tmp, path)  # the commit
    after_save_step("committed")
    for _, old in previous:
        shutil.rmtree(old, ignore_errors=True)
    return path


def drop_replay(checkpoint_dir: Path, name: str = "latest") -> int:
    """Delete checkpoint ``name``'s replay buffer and re-commit its manifest without it; returns
    the bytes freed. What a finished run keeps: its state (policy, optimisers, counters, random
    streams) is verified and stays, so the run is evaluated again as before, at a few MB instead
    of the replay's GB; it can no longer resume training. Also repairs a manifest whose replay
    files were deleted by hand."""
    path = manifest_path(Path(checkpoint_dir), name)
    manifest, folder = read_manifest(path)
    kept = {relative: digest for relative, digest in manifest["files"].items() if not relative.startswith("replay/")}
    for relative, digest in kept.items():
        if not (folder / relative).is_file() or _sha256(folder / relative) != digest:
            raise CheckpointError(f"{folder / relative} is missing or does not match {path}; nothing was dropped")
    replay = folder / "replay"
    freed = sum(p.stat().st_size for p in _files(replay)) if replay.is_dir() else 0
    if kept != manifest["files"]:
        tmp = path.with_name(f".{path.name}.tmp")
        _fsync_write(tmp, json.dumps({**manifest, "replay_transitions": None, "files": kept}, indent=1))
        os.replace(tmp, path)  # the commit: from here the checkpoint is its state alone
    shutil.rmtree(replay, ignore_errors=True)
    return freed


def read_manifest(path: Path) -> tuple[dict[str, Any], Path]:
    """The manifest at ``path`` and the folder it commits, checked for shape (JSON only)."""
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"{path} is a folder; give a checkpoint manifest (checkpoints/<name>.json)")
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CheckpointError(f"{path} is not a readable checkpoint manifest: {first_line(error)}") from None
    if not isinstance(manifest, dict) or manifest.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path} is not a uavbls checkpoint manifest (format_version {FORMAT_VERSION} expected)")
    folder_name = manifest.get("folder")
    files = manifest.get("files")
    if not (isinstance(folder_name, str) and _FOLDER.fullmatch(folder_name) and isinstance(files, dict)):
        raise CheckpointError(f"{path} is not a valid checkpoint manifest (its folder or file list is malformed)")
    return manifest, path.parent / folder_name


def verify(path: Path) -> tuple[dict[str, Any], Path]:
    """Check every file of the checkpoint committed by manifest ``path`` against its digest."""
    manifest, folder = read_manifest(path)
    if not folder.is_dir():
        raise CheckpointError(f"{path} names {folder.name}/, which does not exist")
    expected = manifest["files"]
    present = {str(p.relative_to(folder)) for p in _files(folder)}
    for relative in sorted(set(expected) | present):
        if relative not in expected:
            raise CheckpointError(f"{folder / relative} is not listed in {path}; the checkpoint was altered")
        if relative not in present:
            raise CheckpointError(f"{folder / relative} is missing; the checkpoint is incomplete")
        if _sha256(folder / relative) != expected[relative]:
            raise CheckpointError(
                f"{folder / relative} does not match the digest in {path}: the file is corrupt or was altered"
            )
    return manifest, folder


def load_state_file(path: Path, map_location: str | torch.device = "cpu", *, mmap: bool = False) -> Any:
    """``torch.load(weights_only=True)`` with every failure turned into a one-line :class:`CheckpointError`."""
    try:
        return torch.load(path, map_location=map_location, weights_only=True, mmap=mmap)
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
    except (RuntimeError, EOFError, OSError, ValueError) as error:
        raise CheckpointError(f"{path} is not a readable checkpoint: {first_line(error)}") from None


def load_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The state committed by manifest ``path``, verified, loaded without running any code.

    The returned dict carries ``"manifest"`` and ``"folder"`` (where :func:`load_replay` reads).
    """
    manifest, folder = verify(path)
    state = load_state_file(folder / "state.pt", map_location)
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{folder / 'state.pt'} is not a uavbls checkpoint (format_version {FORMAT_VERSION})")
    counters = state.get("agent", {}).get("counters", {})
    if (counters.get("frames"), counters.get("updates")) != (manifest["frames"], manifest["updates"]):
        raise CheckpointError(f"{folder / 'state.pt'} holds other counters than {path} records")
    return {**state, "manifest": manifest, "folder": folder}


def global_rng_state() -> dict[str, Any]:
    """The process-wide random streams (torch, NumPy's legacy global, CUDA where present), as
    tensors and numbers (safe to load with weights_only)."""
    _, keys, pos, has_gauss, cached = np.random.get_state(legacy=True)
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy_keys": torch.from_numpy(np.asarray(keys).astype(np.int64)),
        "numpy_pos": int(pos),
        "numpy_has_gauss": int(has_gauss),
        "numpy_cached_gaussian": float(cached),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_global_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    keys = state["numpy_keys"].numpy().astype(np.uint32)
    np.random.set_state(("MT19937", keys, state["numpy_pos"], state["numpy_has_gauss"], state["numpy_cached_gaussian"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def rng_state(env_generator: torch.Generator) -> dict[str, Any]:
    """Every random stream a training run draws from, as tensors (safe to load with weights_only)."""
    return {**global_rng_state(), "env": env_generator.get_state()}


def restore_rng_state(state: dict[str, Any], env_generator: torch.Generator) -> None:
    restore_global_rng_state(state)
    env_generator.set_state(state["env"])


def save_replay(buffer: Any, directory: Path) -> None:
    """The buffer's filled transitions and writer cursor as one tensor file (``transitions.pt``),
    and its sampler's state (PER priorities) with TorchRL's memmap-and-JSON ``dumps``. Only the
    filled part of the storage is written, not its capacity."""
    directory = Path(directory)
    directory.mkdir(parents=True)
    filled = len(buffer)
    transitions = buffer.storage.get(torch.arange(filled)).to_dict() if filled else {}
    torch.save(
        {"filled": filled, "transitions": transitions, "writer": buffer.writer.state_dict()},
        directory / "transitions.pt",
    )
    (directory / "sampler").mkdir()
    buffer.sampler.dumps(directory / "sampler")


def load_replay(buffer: Any, directory: Path, *, stored: int) -> None:
    """Inverse of :func:`save_replay`, for a checkpoint already verified. Reads a weights-only
    tensor file, JSON and raw memmaps: TorchRL's whole-buffer ``loads`` and TensorDict's
    ``load_memmap`` may unpickle files, which a shared checkpoint must never be trusted with.
    ``stored`` is the agent's count of transitions written, which the buffer's write count must equal."""
    if len(buffer):
        raise ValueError("load_replay restores into an empty buffer")
    directory = Path(directory)
    saved = load_state_file(directory / "transitions.pt", buffer.storage.device, mmap=True)
    filled, writer = int(saved["filled"]), saved["writer"]
    if int(writer.get("_write_count", stored)) != stored:
        raise CheckpointError(
            f"the replay buffer in {directory} has seen {writer['_write_count']} transitions but the agent "
            f"stored {stored}; they belong to different points of the run"
        )
    try:
        if filled:
            transitions = TensorDict(saved["transitions"], batch_size=[filled], device=buffer.storage.device)
            buffer.storage.set(torch.arange(filled), transitions.clone())
        buffer.writer.load_state_dict(writer)
        buffer.sampler.loads(directory / "sampler")
    except (OSError, ValueError, KeyError, TypeError, RuntimeError) as error:
        raise CheckpointError(f"the replay buffer in {directory} cannot be restored: {first_line(error)}") from None
