"""The Hydra configs of uavbls (``config.yaml`` and its groups), shipped inside the package as
``uavbls.conf``: the entry points load them as ``pkg://uavbls.conf``, so an installed wheel runs
from any folder. In a clone they are this folder, ``conf/``."""

from pathlib import Path

CONF_DIR = Path(__file__).resolve().parent
