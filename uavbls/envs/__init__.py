"""The UAV–BLS simulator: its configuration schema, the batched TorchRL env and a Gymnasium view."""

from uavbls.envs.config import EnvConfig
from uavbls.envs.uav_bls import METRIC_KEYS, ObservationLayout, SimulatorState, UavBlsEnv, unwrap

__all__ = ["METRIC_KEYS", "EnvConfig", "ObservationLayout", "SimulatorState", "UavBlsEnv", "unwrap"]
