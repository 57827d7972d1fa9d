"""The one place that stores every typed schema in Hydra's ConfigStore.

``conf/*.yaml`` start from these nodes (``defaults: [<group>_schema]``). The CLIs call
:func:`register_configs` when they are imported, before Hydra composes; so do tests and
benchmarks that compose ``conf/`` themselves. It imports the schemas and the algorithm registry,
which import nothing of this module, so there is no import cycle.
"""

from __future__ import annotations

from hydra.core.config_store import ConfigStore

from uavbls.algos import ALGORITHMS
from uavbls.config.schema import Config, EvaluateConfig, LoggerConfig, ModelConfig, ReplayConfig
from uavbls.envs.config import EnvConfig
from uavbls.study.config import (
    Fig2Config,
    FleetStudyConfig,
    LaunchJobConfig,
    RecipeScreenConfig,
    Sb3ReferenceConfig,
    ShortfallConfig,
    StudyJobConfig,
    TransferConfig,
)


def register_configs() -> None:
    """Store every schema in Hydra's ConfigStore (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=Config)
    cs.store(name="evaluate_schema", node=EvaluateConfig)
    cs.store(name="fig2_schema", node=Fig2Config)  # the Fig. 2 studies (conf/fig2/)
    cs.store(name="transfer_schema", node=TransferConfig)  # the transfer study (conf/transfer/)
    cs.store(name="sb3_reference_schema", node=Sb3ReferenceConfig)  # SB3 PPO, a study's rules (conf/sb3_reference/)
    cs.store(name="shortfall_schema", node=ShortfallConfig)  # the shortfall diagnostic (conf/shortfall/)
    cs.store(name="recipe_screen_schema", node=RecipeScreenConfig)  # the recipe screen (conf/recipe_screen/)
    cs.store(name="fleet_study_schema", node=FleetStudyConfig)  # the fleet study (conf/fleet/)
    cs.store(name="study_job_schema", node=StudyJobConfig)
    cs.store(name="launch_job_schema", node=LaunchJobConfig)
    cs.store(group="env", name="env_schema", node=EnvConfig)
    cs.store(group="model", name="model_schema", node=ModelConfig)
    cs.store(group="replay", name="replay_schema", node=ReplayConfig)
    cs.store(group="logger", name="logger_schema", node=LoggerConfig)
    for name, algorithm in ALGORITHMS.items():
        cs.store(group="algo", name=f"{name}_schema", node=algorithm.config_class)
