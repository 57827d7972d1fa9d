"""What the multi-agent learners (``mappo``, ``ippo``, ``masac``, ``isac``) share: they fly a
fleet (:class:`~uavbls.envs.fleet.FleetEnv`, any ``env.n_uavs`` including 1) and read and write
the ``("agents", ...)`` keys. The env's done flags are shared by the fleet, at the root; TorchRL's
losses and value estimators want them beside each UAV's reward, so each batch gets a per-UAV copy
(as TorchRL's multi-agent tutorials and BenchMARL do)."""

from __future__ import annotations

from typing import ClassVar

from tensordict import TensorDictBase

from uavbls.models.fleet import ACTION, DONE, OBSERVATION, REWARD, TERMINATED


class FleetAlgorithm:
    """A mix-in before the single-UAV algorithm it generalises (``class Mappo(FleetAlgorithm, Ppo)``)."""

    multi_agent: ClassVar[bool] = True
    # What a transition keeps in the replay buffer (the off-policy learners).
    transition_keys: ClassVar[tuple] = (
        OBSERVATION,
        ACTION,
        ("next", *OBSERVATION),
        ("next", *REWARD),
        ("next", *DONE),
        ("next", *TERMINATED),
    )

    @property
    def n_agents(self) -> int:
        return self.layout.n_uavs  # type: ignore[attr-defined]

    @staticmethod
    def agent_keys() -> dict:
        return {"reward": REWARD, "done": DONE, "terminated": TERMINATED}

    def prepare(self, batch: TensorDictBase) -> TensorDictBase:
        """``batch`` with ``("next", "agents", "done" | "terminated")``: the fleet's flags, one per UAV."""
        reward = batch.get(("next", *REWARD))
        for flag in ("done", "terminated"):
            batch.set(("next", "agents", flag), batch.get(("next", flag)).unsqueeze(-2).expand(reward.shape))
        return batch
