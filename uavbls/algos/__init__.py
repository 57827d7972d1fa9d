"""The registry of algorithms: ``name -> Algorithm class``; tests loop over it.

Adding an algorithm means one module here (its config dataclass and what differs), one YAML under
``conf/algo/`` and one line below.
"""

from __future__ import annotations

from uavbls.algos.base import AlgoConfig, Algorithm, OffPolicyAlgorithm
from uavbls.algos.mappo import Ippo, Mappo
from uavbls.algos.masac import Isac, Masac
from uavbls.algos.ppo import Ppo
from uavbls.algos.sac import Sac
from uavbls.algos.sac_pp import SacPP
from uavbls.algos.td3 import Td3
from uavbls.algos.tqc import Tqc

ALGORITHMS: dict[str, type[Algorithm]] = {
    cls.name: cls for cls in (SacPP, Sac, Td3, Tqc, Ppo, Mappo, Ippo, Masac, Isac)
}
# The multi-agent learners: they fly a fleet (uavbls.envs.fleet.FleetEnv) of any env.n_uavs.
FLEET_ALGORITHMS = tuple(name for name, cls in ALGORITHMS.items() if getattr(cls, "multi_agent", False))

__all__ = ["ALGORITHMS", "FLEET_ALGORITHMS", "AlgoConfig", "Algorithm", "OffPolicyAlgorithm", "get_algorithm"]


def get_algorithm(name: str) -> type[Algorithm]:
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"algo.name={name!r} is unknown: choose one of {sorted(ALGORITHMS)}") from None
