"""Every non-learning policy by name, the planner included: what studies, the training run's
references and the benchmarks build baselines through."""

from __future__ import annotations

from uavbls.policies.baselines import BASELINES, BaselinePolicy, make_heuristic
from uavbls.policies.planner import MpcPolicy

PLANNER = "mpc"  # the model-predictive planner: the reference that "of planner" divides by
POLICIES: dict[str, type[BaselinePolicy]] = {**BASELINES, PLANNER: MpcPolicy}


def make_baseline(name: str, env, **kwargs) -> BaselinePolicy:
    """The baseline ``name`` (a key of :data:`POLICIES`: a heuristic of ``uavbls.policies.baselines``
    or ``"mpc"``, the planner of ``uavbls.policies.planner``) for ``env``; ``kwargs`` go to its constructor."""
    if name == PLANNER:
        return MpcPolicy(env, **kwargs)
    if name not in BASELINES:
        raise ValueError(f"baseline={name!r} is invalid: must be one of {sorted(POLICIES)}")
    return make_heuristic(name, env, **kwargs)
