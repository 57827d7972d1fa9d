"""Metric logging: the run folder's ``metrics.jsonl`` always, plus one TorchRL logger
(``torchrl.record.loggers``: wandb, TensorBoard or CSV) built through ``get_logger``.

A failing backend never stops training: it warns once and the local log carries on.
"""

from __future__ import annotations

import enum
import json
import math
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from torchrl.record.loggers import get_logger

from uavbls.config.schema import LoggerConfig

if TYPE_CHECKING:
    from torchrl.record.loggers import Logger

# TorchRL's CSVLogger layout under the run folder: one file per metric,
# csv/scalars/<namespace>/<name>.csv, rows "step,value" without a header (and csv/texts/hparams0.txt).
CSV_DIR = "csv"


class RunLogger:
    """One line of JSON per logged step (``{"step": frames, "<namespace>/<name>": value}``), and the
    same scalars to the TorchRL logger of ``cfg.backend``."""

    def __init__(
        self,
        cfg: LoggerConfig,
        run_dir: Path,
        *,
        config: dict[str, Any],
        group: str,
        name: str,
        run_id: str | None = None,
    ):
        self.run_dir = run_dir
        self._jsonl = open(run_dir / "metrics.jsonl", "a", buffering=1)  # line-buffered: a crash loses nothing logged
        self.run_id = run_id
        self._backend: Logger | None = None
        self._kind = next((kind for kind in ("wandb", "tensorboard", "csv") if cfg.backend == kind), None)
        if self._kind == "wandb" and cfg.mode == "disabled":
            self._kind = None
        if self._kind is None:
            return
        try:
            self._backend = self._open(cfg, config=config, group=group, name=name)
        except Exception as error:  # wandb without network, key or a valid entity, an unwritable folder: keep training
            warnings.warn(
                f"{self._kind} could not start ({type(error).__name__}: {error}); "
                "continuing with the local metrics log only",
                RuntimeWarning,
                stacklevel=2,
            )

    def _open(self, cfg: LoggerConfig, *, config: dict[str, Any], group: str, name: str) -> Logger:
        if self._kind == "wandb":
            os.environ.setdefault("WANDB_SILENT", "true")
            # WandbLogger passes what it does not take itself on to wandb.init (resume="allow" is its default).
            wandb_kwargs = {
                "project": cfg.project,
                "entity": cfg.entity,
                "group": group,
                "tags": list(cfg.tags),
                "config": config,
                "mode": _plain(cfg.mode),
                "id": self.run_id,  # a resumed run logs to the run of its checkpoint
                "settings": {"init_timeout": cfg.init_timeout_s, "console": "off"},
                "log_env_packages": False,  # it would overwrite config["env"], the environment's section
            }
            logger = get_logger("wandb", str(self.run_dir), name, wandb_kwargs=wandb_kwargs)  # → <run_dir>/wandb/
            self.run_id = logger.experiment.id
        elif self._kind == "tensorboard":
            # Events under <run_dir>/tensorboard/<name>: `tensorboard --logdir <sweep or run dir>`.
            logger = get_logger("tensorboard", str(self.run_dir / "tensorboard"), name)
            logger.log_hparams(_flat_hparams(config))
        else:
            logger = get_logger("csv", str(self.run_dir), CSV_DIR)
            logger.log_hparams(_flat_hparams(config))
        assert logger is not None
        return logger

    def _call(self, what: str, call: Callable[[Logger], object]) -> None:
        """Run ``call`` on the backend; the first failure warns and drops the backend."""
        if self._backend is None:
            return
        try:
            call(self._backend)
        except Exception as error:
            warnings.warn(
                f"{self._kind} {what} failed ({type(error).__name__}: {error}); "
                "continuing with the local metrics log only",
                RuntimeWarning,
                stacklevel=3,
            )
            self._backend = None

    def log(self, metrics: dict[str, float], step: int) -> None:
        clean = {key: float(value) for key, value in metrics.items()}
        self._jsonl.write(
            json.dumps({"step": step, **{k: (v if math.isfinite(v) else str(v)) for k, v in clean.items()}}) + "\n"
        )
        # wandb: one history row per call at wandb's own step = env frames, the dashboard's x axis
        # (TorchRL's default would add a "<namespace>/step" key per namespace and count calls instead).
        extra = {"override_global_step": True} if self._kind == "wandb" else {}
        self._call("logging", lambda backend: backend.log_metrics(clean, step=step, **extra))

    def log_image(self, key: str, path: Path, step: int) -> None:
        """The PNG at ``path`` to TensorBoard or wandb (TorchRL's CSV logger keeps no images: it stays in plots/)."""
        if self._kind == "tensorboard":

            def add_image(backend: Logger) -> None:
                import matplotlib.image  # only where an image is logged (seconds of import)

                pixels = matplotlib.image.imread(path)[..., :3]  # RGBA PNG in [0, 1] → RGB
                backend.experiment.add_image(key, pixels, global_step=step, dataformats="HWC")

            self._call("image logging", add_image)
        elif self._kind == "wandb":

            def upload(backend: Logger) -> None:
                import wandb  # only where an image is uploaded (seconds of import)

                backend.log_metrics({key: wandb.Image(str(path))}, step=step, override_global_step=True)

            self._call("image upload", upload)

    def close(self) -> None:
        self._jsonl.close()
        self._call("close", lambda backend: backend.close())
        self._backend = None  # CSVLogger's files close when it is collected


def _plain(value: Any) -> Any:
    return value.value if isinstance(value, enum.Enum) else value


def _flat_hparams(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"env.n_sensors": 4, "model.actor_hidden": "[32, 32]", ...}``: TensorBoard's hparams take
    only numbers and strings, one level deep."""
    flat: dict[str, Any] = {}
    for key, value in config.items():
        value = _plain(value)
        if isinstance(value, dict):
            flat.update(_flat_hparams(value, f"{prefix}{key}."))
        elif value is None or isinstance(value, (bool, int, float, str)):
            flat[f"{prefix}{key}"] = value
        else:
            flat[f"{prefix}{key}"] = str([_plain(item) for item in value] if isinstance(value, list) else value)
    return flat


def _parse_lines(text: str) -> tuple[list[dict[str, Any]], bool]:
    """The records of a metrics log, and whether its last line was cut short (a crash mid-write).
    Only the last line may be partial: a malformed line elsewhere means the file is not ours."""
    lines = [line for line in text.splitlines() if line.strip()]
    records, partial = [], False
    for number, line in enumerate(lines):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if number != len(lines) - 1 or text.endswith("\n"):
                raise ValueError(f"line {number + 1} of the metrics log is not JSON: {line[:80]!r}") from None
            partial = True
    return records, partial


def read_metrics(run_dir: Path) -> list[dict[str, Any]]:
    """The records of a run's ``metrics.jsonl`` in order (a partial last line is skipped)."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        return []
    return _parse_lines(path.read_text())[0]


@dataclass(frozen=True)
class Truncation:
    kept: int  # records kept
    dropped: int  # records logged after the checkpoint
    partial_line: bool  # a cut-short last line was dropped too


def truncate_metrics(run_dir: Path, *, after_step: int) -> Truncation:
    """Drop the records logged after ``after_step`` (a resumed run logs them again) and a last
    line cut short by a crash, atomically, from ``metrics.jsonl`` and TorchRL's CSV files."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        return Truncation(0, 0, False)
    records, partial = _parse_lines(path.read_text())
    csv_rows = _csv_scalars_until(Path(run_dir), after_step)  # read everything before rewriting anything
    kept = [record for record in records if record["step"] <= after_step]
    _replace(path, "".join(json.dumps(record) + "\n" for record in kept))
    for csv_path, rows in csv_rows.items():
        _replace(csv_path, "".join(row + "\n" for row in rows))
    return Truncation(len(kept), len(records) - len(kept), partial)


def _replace(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _csv_scalars_until(run_dir: Path, after_step: int) -> dict[Path, list[str]]:
    """The rows of each of TorchRL's CSV files (``csv/scalars/**/<name>.csv``, rows ``step,value``)
    up to ``after_step``, without a last row cut short by a crash (no newline)."""
    scalars = run_dir / CSV_DIR / "scalars"
    kept: dict[Path, list[str]] = {}
    for path in sorted(scalars.rglob("*.csv")) if scalars.is_dir() else []:
        text = path.read_text()
        rows = text.splitlines()
        if rows and not text.endswith("\n"):
            rows.pop()
        kept[path] = []
        for number, row in enumerate(rows):
            step, _, value = row.partition(",")
            try:
                int(step), float(value)
            except ValueError:
                raise ValueError(f"line {number + 1} of {path} is not 'step,value': {row[:80]!r}") from None
            if int(step) <= after_step:
                kept[path].append(row)
    return kept
