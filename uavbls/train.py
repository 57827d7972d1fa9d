"""Train an agent on the UAV–BLS simulator: ``python -m uavbls.train algo=sac_pp env.n_sensors=20``.

The command-line face of ``uavbls.training.loop.Training``. ``main`` returns the final evaluation
objective, so Hydra sweepers can optimise it. ``resume=<run_dir>`` continues a killed or
interrupted run from its last checkpoint.
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from uavbls.config.validation import ConfigError
from uavbls.training.builders import load_run_config
from uavbls.training.checkpoint import CheckpointError
from uavbls.training.loop import Interrupted, NonFiniteError, error_message, run


def ignored_resume_overrides() -> list[str]:
    """The command-line overrides a ``resume=`` run does not apply (it continues its own config)."""
    overrides = HydraConfig.get().overrides.task
    return [o for o in overrides if not o.split("=", 1)[0].lstrip("+~").startswith(("resume", "hydra."))]


@hydra.main(config_path="pkg://uavbls.conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    run_dir: Path | None = None
    try:
        if cfg.resume:
            # The run continues in its own folder with its own config; other overrides are ignored.
            run_dir = Path(cfg.resume)
            ignored = ignored_resume_overrides()
            if ignored:
                print(
                    f"resume={run_dir} continues with its own config.yaml; ignoring {' '.join(ignored)}",
                    file=sys.stderr,
                )
            result = run(load_run_config(run_dir), run_dir, resume=True)
        else:
            run_dir = Path(HydraConfig.get().runtime.output_dir)
            result = run(cfg, run_dir, overrides=list(HydraConfig.get().overrides.task))
    except (ConfigError, CheckpointError, NonFiniteError, Interrupted) as error:
        message, status = error_message(error, run_dir)
        print(message, file=sys.stderr)
        if HydraConfig.get().mode == RunMode.MULTIRUN and not isinstance(error, Interrupted):
            raise  # the launcher marks this job failed and the sweep's other jobs carry on
        sys.exit(status)
    return float(result["metrics"]["eval/episode_reward"])


if __name__ == "__main__":
    main()
