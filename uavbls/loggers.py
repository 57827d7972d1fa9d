"""Metric logging: the run folder's ``metrics.jsonl`` always, plus wandb, TensorBoard or CSV.

A failing backend never stops training: it warns once and the local log carries on.
"""

from __future__ import annotations

import csv
import json
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uavbls.config import LoggerConfig


class RunLogger:
    """One line of JSON per logged step (``{"step": frames, "<namespace>/<name>": value}``)."""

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
        self._csv_file = None
        self._wandb_run = None
        self._tensorboard = None
        self.run_id = run_id
        if cfg.backend == "csv":
            path = run_dir / "metrics.csv"
            new = not path.exists()
            self._csv_file = open(path, "a", newline="", buffering=1)
            self._csv = csv.writer(self._csv_file)
            if new:
                self._csv.writerow(["step", "metric", "value"])
        elif cfg.backend == "tensorboard":
            from torchrl.record.loggers.tensorboard import TensorboardLogger

            # Events under <run_dir>/tensorboard/<name>: `tensorboard --logdir <sweep or run dir>`.
            self._tensorboard = TensorboardLogger(exp_name=name, log_dir=str(run_dir / "tensorboard"))
        elif cfg.backend == "wandb" and cfg.mode != "disabled":
            self._wandb_run = self._init_wandb(cfg, config=config, group=group, name=name, run_id=run_id)

    def _init_wandb(self, cfg: LoggerConfig, **kwargs):
        try:
            import wandb

            os.environ.setdefault("WANDB_SILENT", "true")
            run = wandb.init(
                project=cfg.project,
                entity=cfg.entity,
                group=kwargs["group"],
                name=kwargs["name"],
                tags=list(cfg.tags),
                config=kwargs["config"],
                dir=str(self.run_dir),
                mode=cfg.mode,  # type: ignore[arg-type]  # validated by LoggerConfig
                id=kwargs["run_id"],
                resume="allow",
                settings=wandb.Settings(init_timeout=cfg.init_timeout_s, console="off"),
            )
            self.run_id = run.id
            return run
        except Exception as error:  # any wandb failure (no network, no key, bad entity): keep training
            warnings.warn(
                f"wandb could not start ({type(error).__name__}: {error}); continuing with the local metrics log only",
                RuntimeWarning,
                stacklevel=2,
            )
            return None

    def log(self, metrics: dict[str, float], step: int) -> None:
        clean = {key: float(value) for key, value in metrics.items()}
        self._jsonl.write(
            json.dumps({"step": step, **{k: (v if math.isfinite(v) else str(v)) for k, v in clean.items()}}) + "\n"
        )
        if self._csv_file is not None:
            self._csv.writerows([step, key, value] for key, value in clean.items())
        if self._tensorboard is not None:
            for key, value in clean.items():
                self._tensorboard.log_scalar(key, value, step=step)
        if self._wandb_run is not None:
            try:
                self._wandb_run.log(clean, step=step)
            except Exception as error:
                warnings.warn(
                    f"wandb.log failed ({error}); continuing with the local metrics log only",
                    RuntimeWarning,
                    stacklevel=2,
                )
                self._wandb_run = None

    def log_image(self, key: str, path: Path, step: int) -> None:
        if self._tensorboard is not None:
            import matplotlib.image

            pixels = matplotlib.image.imread(path)[..., :3]  # RGBA PNG in [0, 1] → RGB
            self._tensorboard.experiment.add_image(key, pixels, global_step=step, dataformats="HWC")
        if self._wandb_run is None:
            return
        import wandb

        try:
            self._wandb_run.log({key: wandb.Image(str(path))}, step=step)
        except Exception as error:
            warnings.warn(f"wandb image upload failed ({error})", RuntimeWarning, stacklevel=2)

    def close(self) -> None:
        self._jsonl.close()
        if self._csv_file is not None:
            self._csv_file.close()
        if self._tensorboard is not None:
            self._tensorboard.experiment.close()
        if self._wandb_run is not None:
            self._wandb_run.finish()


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
    line cut short by a crash, atomically."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        return Truncation(0, 0, False)
    records, partial = _parse_lines(path.read_text())
    kept = [record for record in records if record["step"] <= after_step]
    tmp = path.with_name(".metrics.jsonl.tmp")
    tmp.write_text("".join(json.dumps(record) + "\n" for record in kept))
    os.replace(tmp, path)
    csv_path = Path(run_dir) / "metrics.csv"
    if csv_path.exists():
        rows = csv_path.read_text().splitlines()
        kept_rows = rows[:1] + [
            row for row in rows[1:] if row.split(",", 1)[0].isdigit() and int(row.split(",", 1)[0]) <= after_step
        ]
        tmp = csv_path.with_name(".metrics.csv.tmp")
        tmp.write_text("".join(row + "\n" for row in kept_rows))
        os.replace(tmp, csv_path)
    return Truncation(len(kept), len(records) - len(kept), partial)
