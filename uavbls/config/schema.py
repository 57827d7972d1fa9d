"""Typed schemas of every Hydra config group, stored in Hydra's ConfigStore.

Each YAML file under ``conf/`` starts from one of these schemas (``defaults: [<group>_schema]``),
so an unknown key, a wrongly typed value or a string outside a field's closed set of choices (a
:class:`~uavbls.config.validation.Choice` enum) fails when the config is composed, and
:func:`to_config` (called before anything is built) runs the ``__post_init__`` range checks.
Network input/output shapes never live here: they come from the env specs.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar, overload

from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from uavbls.config.validation import (
    Choice,
    ConfigError,
    convert_choices,
    first_line,
    require,
    require_device,
    require_finite_numbers,
)
from uavbls.envs.config import EnvConfig

T = TypeVar("T")


class Actor(Choice):
    """``model.actor``: the actor's backbone; ``auto`` is the algorithm's default."""

    auto = "auto"
    performer = "performer"
    mlp = "mlp"


class Activation(Choice):
    """``model.activation``."""

    relu = "relu"
    tanh = "tanh"
    elu = "elu"


class CriticNorm(Choice):
    """``model.critic_norm``."""

    none = "none"
    layer = "layer"


class Critic(Choice):
    """``model.critic``: the Q (or value) networks' architecture."""

    mlp = "mlp"
    set = "set"


class Tokens(Choice):
    """``model.tokens``: what the Performer actor's tokens are."""

    temporal = "temporal"
    sensors = "sensors"


class Attention(Choice):
    """``model.attention``."""

    favor = "favor"
    softmax = "softmax"


class ReplayKind(Choice):
    """``replay.kind``; ``auto`` is the algorithm's default."""

    auto = "auto"
    prioritized = "prioritized"
    uniform = "uniform"


class LoggerBackend(Choice):
    """``logger.backend``."""

    wandb = "wandb"
    tensorboard = "tensorboard"
    csv = "csv"
    none = "none"


class WandbMode(Choice):
    """``logger.mode``: wandb's mode."""

    offline = "offline"
    online = "online"
    disabled = "disabled"


# ``compile.mode``: torch.compile's modes. Their names hold hyphens, so the enum is made with the
# functional API (a member's name must equal its value: OmegaConf looks members up by name).
CompileMode = Choice(  # type: ignore[misc]
    "CompileMode",
    [(mode, mode) for mode in ("default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")],
    module=__name__,
    qualname="CompileMode",
)


@dataclass
class ModelConfig:
    """Actor and critic networks (widths only; shapes come from the env specs)."""

    actor: Actor = Actor.auto  # "performer" | "mlp" | "auto" (the algorithm's default: performer for sac_pp)
    # 128×128 rather than the MuJoCo-standard 256×256: a third of the compute per update, so the
    # default run learns within a few CPU minutes (model.actor_hidden=[256,256] restores it).
    actor_hidden: list[int] = field(default_factory=lambda: [128, 128])  # MLP actor / Performer head widths
    critic_hidden: list[int] = field(default_factory=lambda: [128, 128])  # Q-network (or PPO value) widths
    activation: Activation = Activation.relu  # "relu" | "tanh" | "elu"
    # "layer": a LayerNorm after each hidden layer of the Q (or value) networks, as FastSAC's and
    # FastTD3's critics, against value overestimation when few large updates meet much new data.
    critic_norm: CriticNorm = CriticNorm.none  # "none" | "layer"
    # "mlp": the flat observation (and action); "set": a DeepSets encoder over the sensor tokens,
    # invariant to their order and independent of their number (docs/generalisation.md).
    critic: Critic = Critic.mlp  # "mlp" | "set" (Q networks and PPO's value network alike)
    # Width of the set critic's per-token network φ. It runs on every (sample, token) pair, so
    # its cost grows with N; ρ keeps critic_hidden. A SAC-PP token update at N = 20, batch 1024,
    # one thread: 225 ms at 32, 294 ms at 64, 486 ms at 128 (bench_scaling, docs/generalisation.md).
    set_width: int = 32
    # Performer actor (Choromanski et al. 2021). "temporal": the last `history` observations are the
    # tokens (the paper's temporal-dependency motivation); "sensors": one token per sensor plus a
    # UAV token, which makes the actor independent of the number of sensors.
    tokens: Tokens = Tokens.temporal
    history: int = 4  # K, observations per temporal token sequence (also fed to the critic)
    d_model: int = 32  # attention width (small: the tokens are few and the update must stay cheap on CPU)
    n_heads: int = 2
    n_layers: int = 1
    n_features: int = 32  # FAVOR+ random features per head
    attention: Attention = Attention.favor  # "favor" (linear, FAVOR+) | "softmax" (exact attention)
    redraw_every: int = 1000  # redraw FAVOR+ features every N gradient updates (0 = never)

    def __post_init__(self) -> None:
        convert_choices(self, "model")
        for name in ("actor_hidden", "critic_hidden"):
            widths = getattr(self, name)
            require(
                len(widths) > 0 and all(w >= 1 for w in widths),
                f"model.{name}",
                widths,
                "must be a non-empty list of integers >= 1",
            )
        for name in ("set_width", "history", "d_model", "n_heads", "n_layers", "n_features"):
            require(getattr(self, name) >= 1, f"model.{name}", getattr(self, name), "must be an integer >= 1")
        require(
            self.d_model % self.n_heads == 0,
            "model.d_model",
            self.d_model,
            f"must be divisible by model.n_heads={self.n_heads}",
        )
        require(self.redraw_every >= 0, "model.redraw_every", self.redraw_every, "must be >= 0 (0 = never redraw)")


@dataclass
class ReplayConfig:
    """Replay buffer of the off-policy algorithms; prioritized = PER (Schaul et al. 2016)."""

    kind: ReplayKind = ReplayKind.auto  # "prioritized" | "uniform" | "auto" (the algorithm's default)
    capacity: int = 1_000_000  # transitions kept
    alpha: float = 0.6  # PER prioritisation exponent α (Schaul et al.: 0.6 proportional)
    beta_init: float = 0.4  # PER importance-sampling exponent β at the start ...
    beta_final: float = 1.0  # ... annealed linearly to this value over train.total_frames
    eps: float = 1e-6  # added to |δ| so no transition gets zero priority

    def __post_init__(self) -> None:
        convert_choices(self, "replay")
        require(self.capacity >= 1, "replay.capacity", self.capacity, "must be an integer >= 1")
        require(self.alpha >= 0, "replay.alpha", self.alpha, "must be >= 0")
        for name in ("beta_init", "beta_final"):
            require(0 <= getattr(self, name) <= 1, f"replay.{name}", getattr(self, name), "must lie in [0, 1]")
        require(self.eps > 0, "replay.eps", self.eps, "must be > 0")


@dataclass
class LoggerConfig:
    """Where metrics go besides the run folder's ``metrics.jsonl`` (always written)."""

    # "tensorboard" needs the tensorboard package: pip install -e ".[tensorboard]"
    backend: LoggerBackend = LoggerBackend.wandb
    mode: WandbMode = WandbMode.offline  # wandb mode: "offline" (no account or network) | "online" | "disabled"
    project: str = "uavbls"
    entity: str | None = None
    group: str | None = None  # wandb group; None = "<algo>-n<sensors>" so seeds of one setting group together
    tags: list[str] = field(default_factory=list)
    init_timeout_s: float = 30.0  # give up on wandb.init after this long and continue with the local log

    def __post_init__(self) -> None:
        convert_choices(self, "logger")
        require(
            self.backend != "tensorboard" or importlib.util.find_spec("tensorboard") is not None,
            "logger.backend",
            self.backend,
            'needs the tensorboard package: pip install -e ".[tensorboard]"',
        )
        require(self.init_timeout_s > 0, "logger.init_timeout_s", self.init_timeout_s, "must be > 0")


@dataclass
class TrainConfig:
    """Budget and cadence of a training run."""

    total_frames: int = 20_480  # environment steps summed over all parallel envs
    n_envs: int = 8  # B, batch size of the collection env
    eval_every_frames: int = 4_096  # deterministic evaluation cadence
    checkpoint_every_frames: int = 8_000  # latest checkpoint cadence, at the next common episode end (also at the end)
    # Stop after this many seconds of training (evaluation time excluded) at the next batch, then
    # checkpoint, evaluate and report as at the end; resume= continues toward total_frames.
    max_wall_s: float | None = None
    # Stop once the evaluation reward has flattened (uavbls.training.plateau.plateau_reached): the mean of the
    # last plateau_window evaluations exceeds the mean of the plateau_window before them by less
    # than plateau_tolerance (reward units), and their standard deviation is below it too.
    # null: never; train to total_frames or max_wall_s.
    plateau_window: int | None = None
    plateau_tolerance: float = 10.0
    progress: bool = True  # tqdm progress bar
    plots: bool = True  # training-curve and trajectory PNGs at the end
    # Also checkpoint the replay buffer (content and PER priorities), so that resume=<run_dir>
    # continues exactly; costs disk ≈ bytes per transition × buffer size (docs/reliability.md).
    checkpoint_replay: bool = True

    def __post_init__(self) -> None:
        for name in ("total_frames", "n_envs", "eval_every_frames", "checkpoint_every_frames"):
            require(getattr(self, name) >= 1, f"train.{name}", getattr(self, name), "must be an integer >= 1")
        if self.max_wall_s is not None:
            require(self.max_wall_s > 0, "train.max_wall_s", self.max_wall_s, "must be > 0 or null")
        if self.plateau_window is not None:
            require(
                self.plateau_window >= 1, "train.plateau_window", self.plateau_window, "must be an integer >= 1 or null"
            )
        require(self.plateau_tolerance >= 0, "train.plateau_tolerance", self.plateau_tolerance, "must be >= 0")


@dataclass
class EvalConfig:
    """Deterministic evaluation on held-out episode seeds (same sensor map, fresh traffic)."""

    episodes: int = 8  # evaluated in parallel as one batch
    seed_offset: int = 1_000_003  # eval seeds = seed + seed_offset: disjoint from training seeds

    def __post_init__(self) -> None:
        require(self.episodes >= 1, "eval.episodes", self.episodes, "must be an integer >= 1")


@dataclass
class CompileConfig:
    """``torch.compile`` of the loss computation (its backward is compiled too, by AOTAutograd).

    Off by default: on CPU inductor needs a C++ compiler at run time, and the first update pays
    ≈ 6–16 s of compilation, which a short run barely wins back (docs/performance.md measures
    both).
    """

    enabled: bool = False
    mode: CompileMode = CompileMode["default"]  # torch.compile's mode; reduce-overhead uses CUDA graphs
    # Inductor's fallback_random: compiled code draws its random numbers with eager's kernels, so a
    # compiled update samples the same noise as the eager one for a seed (and learns the same).
    fallback_random: bool = True
    # Inductor's CPU vector width in bits (its cpp.simdlen): 512 = AVX-512, 256 = AVX2, 1 = scalar
    # kernels, null = inductor's choice. 1 because on the project's Xeon every vectorised variant
    # made the compiled SAC loss no faster than eager, while scalar kernels made it ≈ 1.3× faster
    # (the profile_update benchmark, docs/performance.md). No effect on CUDA.
    cpu_simdlen: int | None = 1

    def __post_init__(self) -> None:
        convert_choices(self, "compile")
        require(
            self.cpu_simdlen in (None, 1, 256, 512),
            "compile.cpu_simdlen",
            self.cpu_simdlen,
            "must be 1 (scalar), 256, 512 or null",
        )


@dataclass
class Config:
    """The root config of ``python -m uavbls.train``."""

    env: EnvConfig = MISSING
    algo: Any = MISSING  # one of the schemas in uavbls.algos (selected with algo=<name>)
    model: ModelConfig = MISSING
    replay: ReplayConfig = MISSING
    logger: LoggerConfig = MISSING
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    compile: CompileConfig = field(default_factory=CompileConfig)
    seed: int = 0
    device: str = "auto"  # "auto" (CUDA when available) | "cpu" | "cuda" | "cuda:N"
    # torch intra-op threads. 1 by default: the networks are small, so a second thread gains
    # little, while a core busy with another job stalls every parallel op (measured: a default
    # run beside other jobs made 64 frames/s with 1 thread and 6 with 2). None = all cores.
    threads: int | None = 1
    run_name: str | None = None  # wandb run name; None = "<algo>-s<seed>"
    resume: str | None = None  # a run folder to continue from its last checkpoint (checkpoints/latest.json)
    overwrite: bool = False  # train into a folder that already holds a run, deleting that run's files

    def __post_init__(self) -> None:
        require_device(self.device)
        require(0 <= self.seed < 2**63, "seed", self.seed, "must be an integer in [0, 2^63)")
        if self.threads is not None:
            require(self.threads >= 1, "threads", self.threads, "must be an integer >= 1 or null")
        # Cross-group consistency (each group checked its own ranges already).
        algo = self.algo
        if hasattr(algo, "frames_per_batch"):
            require(
                algo.frames_per_batch % self.train.n_envs == 0,
                "algo.frames_per_batch",
                algo.frames_per_batch,
                f"must be a multiple of train.n_envs={self.train.n_envs}",
            )
        if hasattr(algo, "batch_size"):
            require(
                algo.batch_size <= self.replay.capacity,
                "algo.batch_size",
                algo.batch_size,
                f"must be <= replay.capacity={self.replay.capacity}",
            )


@dataclass
class EvaluateConfig:
    """Arguments of ``python -m uavbls.evaluate``."""

    run_dir: str = MISSING  # a training run folder (holds config.yaml and checkpoints/)
    checkpoint: str = "best"  # "best" | "latest" | the path of a checkpoint manifest (checkpoints/<name>.json)
    episodes: int = 16  # evaluated in parallel as one batch
    seed: int | None = None  # episode seed; None = training seed + 2 × eval.seed_offset (held out)
    device: str = "cpu"  # "cpu" | "cuda" | "cuda:N" | "auto"
    # Also score the model-predictive planner (uavbls.policies.planner, its defaults) on the same episodes,
    # beside the Tour and Greedy: ≈ 0.3 s per slot for 8 episodes on one CPU core (docs/algorithms.md)
    planner: bool = False
    # Evaluate on another scenario than the run's (zero-shot transfer): only the env.* keys given
    # on the command line change the run's env config, e.g. env.n_sensors=40 env.layout=resample
    # env.area.size_x_m=600. A policy tied to N is refused a different env.n_sensors.
    env: EnvConfig = field(default_factory=EnvConfig)

    def __post_init__(self) -> None:
        path = Path(self.run_dir)
        require(
            path.is_dir(),
            "run_dir",
            self.run_dir,
            "must be a training run folder" + (" (it is a file)" if path.is_file() else " (it does not exist)"),
        )
        require(self.episodes >= 1, "episodes", self.episodes, "must be an integer >= 1")
        require_device(self.device)
        if self.seed is not None:
            require(0 <= self.seed < 2**63, "seed", self.seed, "must be an integer in [0, 2^63) or null")


@overload
def to_config(cfg: DictConfig) -> Config: ...
@overload
def to_config(cfg: DictConfig, schema: type[T]) -> T: ...
def to_config(cfg: DictConfig, schema: type = Config) -> Any:
    """Turn a composed DictConfig into typed dataclasses, running every range check and the
    finiteness check of every number (:func:`require_finite_numbers`).

    Raises :class:`ConfigError` with a one-line message naming the field.
    """
    try:
        require_finite_numbers(OmegaConf.to_container(cfg, resolve=True))
        config = OmegaConf.to_object(cfg)
    except OmegaConfBaseException as error:
        raise ConfigError(first_line(error)) from None
    assert isinstance(config, schema)
    return config
