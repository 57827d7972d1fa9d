"""Training configs composed as ``python -m uavbls.train`` composes them, from Python.

Its own module (not :mod:`uavbls.study.jobs`, which runs as ``__main__`` in a launcher's job): the
per-process cache below is pickled by reference when a job function that uses it is sent to a
worker, and a reference into ``__main__`` would not resolve there.
"""

from __future__ import annotations

import copy
import functools
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.singleton import Singleton
from omegaconf import DictConfig, OmegaConf

from uavbls.conf import CONF_DIR
from uavbls.config.schemas import register_configs


def compose_config(config_dir: Path, name: str, overrides: list[str]) -> DictConfig:
    """Config ``name`` of ``config_dir`` with ``overrides``, composed as Hydra's CLI would; it
    works inside a running Hydra app too (a launcher's job), whose global state it leaves as it was."""
    saved = Singleton._instances.pop(GlobalHydra, None)
    try:
        with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
            return compose(name, overrides=list(overrides))
    finally:
        Singleton._instances.pop(GlobalHydra, None)
        if saved is not None:
            Singleton._instances[GlobalHydra] = saved


# Values a study varies across otherwise identical runs. Hydra sets a value override on the
# composed config after the defaults (OmegaConf.update); so composing the rest once and setting
# these on a copy gives the same config, where each composition costs about a second.
PER_RUN_KEYS = ("seed", "run_name")


def compose_train_config(overrides: list[str]) -> DictConfig:
    """The config ``python -m uavbls.train <overrides>`` would run, composed from ``conf/``."""
    per_run = [o for o in overrides if o.split("=", 1)[0] in PER_RUN_KEYS]
    cfg = copy.deepcopy(_composed_train_config(tuple(o for o in overrides if o not in per_run)))
    for override in OverridesParser.create().parse_overrides(per_run):
        OmegaConf.update(cfg, override.key_or_group, override.value(), merge=True)
    return cfg


@functools.lru_cache(maxsize=64)
def _composed_train_config(overrides: tuple[str, ...]) -> DictConfig:
    """``conf/config.yaml`` composed with ``overrides``, once per process (callers get copies)."""

    register_configs()
    return compose_config(CONF_DIR, "config", list(overrides))
