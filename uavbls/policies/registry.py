"""Every non-learning policy by name, the planner included: what studies, the training run's
references and the benchmarks build baselines through, for one UAV or a fleet."""

from __future__ import annotations

from uavbls.envs import unwrap
from uavbls.envs.fleet import FleetEnv
from uavbls.policies.baselines import BASELINES, BaselinePolicy, make_heuristic
from uavbls.policies.fleet import FLEET_BASELINES, make_fleet_baseline
from uavbls.policies.planner import MpcPolicy

PLANNER = "mpc"  # the model-predictive planner: the reference that "of planner" divides by
POLICIES: dict[str, type[BaselinePolicy]] = {**BASELINES, PLANNER: MpcPolicy}
FLEET_POLICIES = (*FLEET_BASELINES, PLANNER)  # what flies a fleet (uavbls.policies.fleet, then the planner)


def make_baseline(name: str, env, **kwargs) -> BaselinePolicy:
    """The baseline ``name`` for ``env``; ``kwargs`` go to its constructor. For one UAV a key of
    :data:`POLICIES` (a heuristic of ``uavbls.policies.baselines`` or ``"mpc"``, the planner of
    ``uavbls.policies.planner``); for a fleet one of :data:`FLEET_POLICIES` (the planner then plans
    the joint action)."""
    if name == PLANNER:
        return MpcPolicy(env, **kwargs)
    if isinstance(unwrap(env), FleetEnv):
        return make_fleet_baseline(name, env, **kwargs)
    if name not in BASELINES:
        raise ValueError(f"baseline={name!r} is invalid: must be one of {sorted(POLICIES)}")
    return make_heuristic(name, env, **kwargs)
