"""The typed config of a study (``conf/fig2/``): its learners, baselines, seeds, budget and
held-out episodes, and the constants every study shares; and the typed arguments of the other
study commands (``conf/transfer/``, ``conf/sb3_reference/``, ``conf/shortfall/``, ``conf/recipe_screen/``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import MISSING

from uavbls.config.validation import require, require_device

# Hydra launchers that spread a study's jobs (uavbls.study.launch): joblib (local lanes), submitit_local
# (a local pool), slurm_cluster or submitit_slurm (a SLURM cluster), basic (one at a time).
LAUNCHERS = ("joblib", "submitit_local", "submitit_slurm", "slurm_cluster", "basic")
# The held-out episodes' seed of every study: no training or tuning run draws its episodes from it.
HELD_OUT_SEED = 20_250_702
# What a learning curve can be drawn against: environment frames, gradient updates, or seconds of
# training (information only: no verdict reads the seconds), each with its axis label.
CURVE_AXES = {
    "frames": "environment steps",
    "updates": "gradient updates",
    "train_s": "seconds of training (one CPU thread)",
}


@dataclass
class VariantConfig:
    """One learning policy: its name in figures and the ``uavbls.train`` overrides that define it."""

    label: str = MISSING
    overrides: list[str] = field(default_factory=list)


@dataclass
class BaselineConfig:
    """One non-learning policy of ``uavbls.policies.baselines``."""

    label: str = MISSING
    name: str = MISSING  # a key of uavbls.policies.baselines.BASELINES
    kwargs: dict[str, Any] = field(default_factory=dict)  # constructor arguments
    seeded: bool = False  # True: one "run" per experiment seed (the policy's own randomness)


@dataclass
class ExternalConfig:
    """A learner trained outside this project's code, shown beside ours where the store holds its
    records for the study (``<id>_s<seed>.json``, on the same env and held-out episodes), held to
    the rules of the study's PPO (``uavbls.study.external``); the study never trains it."""

    label: str = MISSING


@dataclass
class Fig2Config:
    """Arguments of a study's command (``command``); profiles in ``conf/fig2/profile/`` set the
    budget. Registered as ``fig2_schema`` by ``uavbls.config.schemas``. Relative paths are read
    from the folder the study is started in (the clone's root for the committed studies)."""

    name: str = "paper_fig2"  # experiment name: the wandb group of every run, and its folder in the store
    out_dir: str = (
        "outputs/${name}"  # figures, tables, the plan and logs; run folders under <out_dir>/runs/ (not in git)
    )
    store_dir: str = MISSING  # the results store's folder of this study (committed; conf/fig2 sets it)
    command: str = MISSING  # the command that runs the study, as its tables and the docs' blocks quote it
    report_only: bool = False  # true: regenerate the outputs from the store alone, training nothing
    # A study trains only from a clean commit, so that every record names the code that made it;
    # true: train from a tree with uncommitted changes anyway (its records' commit says +dirty).
    allow_dirty: bool = False
    docs: str | None = None  # a Markdown file whose generated blocks are re-rendered afterwards (docs/results.md)
    variants: dict[str, VariantConfig] = field(default_factory=dict)  # every known learning policy
    algorithms: list[str] = field(default_factory=list)  # the variants trained, in figure order
    baselines: dict[str, BaselineConfig] = field(default_factory=dict)  # non-learning policies, in figure order
    external: dict[str, ExternalConfig] = field(default_factory=dict)  # outside learners (kind "external")
    reference: str = "sac_pp"  # the policy whose probability of improvement over each other one is reported
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    # The order the runs are dispatched in: "learner" (each learner's seeds in turn) or "seed"
    # (every learner's seed s before any learner's next seed, so a study that stops part-way holds
    # every learner). Which runs, and their numbers, do not depend on it.
    run_order: str = "learner"
    total_frames: int = MISSING  # environment steps per run (set by the profile): the frame cap
    frame_caps: dict[str, int] = field(
        default_factory=dict
    )  # a learner's own frame cap, by variant (else total_frames)
    observation: str = "paper"  # env.observation of every run: the paper's state, or rich (the Markov one)
    # train.plateau_window / plateau_tolerance of every run: stop once the held-out evaluation reward,
    # taken every train.eval_every_frames, has flattened (uavbls.training.plateau.plateau_reached); null: train
    # to the frame cap. Both count frames, never seconds, so a result does not depend on the machine.
    plateau_window: int | None = None
    plateau_tolerance: float = 10.0
    curve_key: str = "eval/episode_reward"  # panel (a)'s metric: a key of the runs' held-out evaluations
    curve_axis: str = "frames"  # panel (a)'s x axis: environment frames, updates, or train_s (seconds of training)
    train_overrides: list[str] = field(default_factory=list)  # given to every run (e.g. a smaller env)
    algo_overrides: dict[str, list[str]] = field(default_factory=dict)  # extra overrides per algo=<name>
    logger: str = "wandb"  # logger of the training runs (wandb runs offline unless logger.mode=online)
    threads: int = 1  # torch threads per run
    # Hydra launcher that runs the training jobs (uavbls.study.jobs): joblib (local lanes), submitit_local
    # (a local pool), slurm_cluster or submitit_slurm (a SLURM cluster), basic (one at a time).
    launcher: str = "joblib"
    launcher_overrides: list[str] = field(default_factory=list)  # e.g. [hydra.launcher.partition=cpu]
    # joblib lanes; None = CPU cores // threads (2 on the project's 2-core machine). Each run is
    # seeded on its own and budgeted in frames, so the results do not depend on it.
    jobs: int | None = None
    device: str = "cpu"  # device of training and evaluation ("auto" picks CUDA when present)
    eval_episodes: int = 16  # held-out episodes per policy (one batch)
    eval_seed: int = HELD_OUT_SEED  # their episode seed, shared by every policy; differs from training seeds
    checkpoint: str = "latest"  # evaluated checkpoint: the end of training, not selected on eval seeds
    curve_points: int = 50  # points of the common step grid of the learning curves
    confidence: float = 0.95
    n_boot: int = 2000  # bootstrap replicates
    stats_seed: int = 0
    # Where the decision benchmark keeps the planner's and the learners' decision
    # times, which the planner tables quote (a missing file: not measured).
    decision_bench: str = MISSING

    def __post_init__(self) -> None:
        if self.jobs is not None and self.jobs < 1:
            raise ValueError(
                f"jobs={self.jobs!r} is invalid: must be an integer >= 1, or null for CPU cores // threads"
            )
        if self.observation not in ("paper", "rich"):
            raise ValueError(f"observation={self.observation!r} is invalid: must be 'paper' or 'rich'")
        if not self.curve_key.startswith("eval/"):
            raise ValueError(f"curve_key={self.curve_key!r} is invalid: the store keeps the eval/ curves only")
        if self.run_order not in ("learner", "seed"):
            raise ValueError(f"run_order={self.run_order!r} is invalid: must be 'learner' or 'seed'")
        if self.curve_axis not in CURVE_AXES:
            raise ValueError(f"curve_axis={self.curve_axis!r} is invalid: must be one of {', '.join(CURVE_AXES)}")
        if self.launcher not in LAUNCHERS:
            raise ValueError(f"launcher={self.launcher!r} is invalid: must be one of {', '.join(LAUNCHERS)}")
        unknown = set(self.frame_caps) - set(self.variants)
        if self.variants and unknown:
            raise ValueError(f"frame_caps names {sorted(unknown)}, which are not variants ({sorted(self.variants)})")


def budget(cfg: Fig2Config) -> str:
    """Each run's training budget, in words."""
    caps = {cfg.frame_caps.get(v, cfg.total_frames) for v in cfg.algorithms}
    cap = f"{caps.pop()} frames" if len(caps) == 1 else "a frame cap per learner"
    if cfg.plateau_window is None:
        return cap
    return f"until a plateau (window {cfg.plateau_window}, tolerance {cfg.plateau_tolerance:g}) or {cap}"


@dataclass
class StudyJobConfig:
    """Arguments of ``python -m uavbls.study.jobs``: one job per ``run`` of a multirun over run names."""

    plan: str = MISSING  # the study's plan (JSON), written by the study
    run: str = MISSING  # the name of the run this job trains or reuses


@dataclass
class LaunchJobConfig:
    """Arguments of ``python -m uavbls.study.launch``: one job per ``job`` of a multirun over job names."""

    plan: str = MISSING  # the plan (JSON) of module calls, written by write_call_plan
    job: str = MISSING  # the name of the call this job runs


@dataclass
class TransferConfig:
    """Arguments of the transfer study (``conf/transfer/transfer_study.yaml``, which sets its paths):
    token policies trained at ``train_n`` sensors, evaluated zero-shot at ``eval_n`` and ``areas``."""

    algo: str = "sac_pp"  # the learner of every run
    train_n: list[int] = field(
        default_factory=lambda: [20, 10]
    )  # sensors the token runs train at; the first is the source
    eval_n: list[int] = field(default_factory=lambda: [5, 10, 20, 30, 50])  # sensors the source is evaluated at
    areas: list[float] = field(default_factory=lambda: [400.0, 600.0])  # square area sides [m] it is evaluated on
    seeds: list[int] = field(default_factory=lambda: [0, 1])
    frames: int = 3_072_000  # each run's frame cap (it stops earlier at its plateau, with plateau=true)
    # true: a run stops at the plateau rule (window 5, tolerance 10: the committed study); false: every run
    # trains to `frames`, the equal-budget rule of [FIG2-BUDGET], into a store folder of its own (-equal)
    plateau: bool = True
    eval_every: int = 51_200  # frames between a run's evaluations (the plateau rule reads them)
    episodes: int = 16  # held-out episodes of every evaluation (seed HELD_OUT_SEED)
    jobs: int = 2  # joblib lanes
    launcher: str = "joblib"  # one of LAUNCHERS
    work_dir: str = "outputs/transfer_study"  # run folders and logs (not in git)
    store: str | None = None  # the store folder; None: the clone's store folder transfer_study-<algo>
    out: str = MISSING  # the study's results (JSON; its figure beside it)
    planner: bool = False  # score the MPC planner beside the Tour in every cell (about 0.3 s per slot)
    quick: bool = False  # a smoke run: tiny scenario and budget, one seed
    report: bool = False  # only print the table and draw the figure of ``out``
    store_only: bool = False  # train nothing: ``out``, table and figure from the store so far, pending runs named
    allow_dirty: bool = False  # train from a tree with uncommitted changes (the records say +dirty)

    def __post_init__(self) -> None:
        if self.launcher not in LAUNCHERS:
            raise ValueError(f"launcher={self.launcher!r} is invalid: must be one of {', '.join(LAUNCHERS)}")
        if not self.train_n or not self.seeds:
            raise ValueError("train_n and seeds each need at least one value")
        if self.jobs < 1 or self.episodes < 1 or self.frames < 1 or self.eval_every < 1:
            raise ValueError("jobs, episodes, frames and eval_every must be integers >= 1")


@dataclass
class Sb3ReferenceConfig:
    """Arguments of the SB3 reference (``conf/sb3_reference/sb3_reference.yaml``): Stable-Baselines3's
    PPO at its defaults, trained under a Fig. 2 study's own rules (``uavbls.study.external``) into that
    study's store. The study is named by its own overrides, as its command takes them."""

    # The Fig. 2 study's overrides (conf/fig2/paper_fig2.yaml), each a quoted string of the list:
    # study=['profile=converged','observation=rich']. The study sets the env, the rules and the store.
    study: list[str] = field(default_factory=list)
    seeds: list[int] | None = None  # the seeds trained (or reused); null: the study's seeds
    # The SB3 models and resume files (not in git); null: outputs/sb3_reference/<the study's name>,
    # from the folder the command is started in.
    work_dir: str | None = None
    allow_dirty: bool = False  # train from a tree with uncommitted changes (the records say +dirty)

    def __post_init__(self) -> None:
        if self.seeds is not None:
            require(len(self.seeds) > 0, "seeds", self.seeds, "must name at least one seed, or be null for the study's")
            require(all(s >= 0 for s in self.seeds), "seeds", self.seeds, "must be integers >= 0")


@dataclass
class ShortfallConfig:
    """Arguments of the shortfall diagnostic (``conf/shortfall/shortfall.yaml``, which sets its paths):
    every finished run folder under ``runs`` and the MPC planner, the Tour and Greedy (P_max) rolled
    out on a study's held-out episodes, their reward terms, sensors, horizon and flight measured."""

    # A study's folder of run folders (<variant>_s<seed>-<key>, e.g. <out_dir>/runs of a Fig. 2
    # study); the run folders that finished (eval_summary.json, config.yaml and the checkpoint) are
    # analysed, the others skipped. Needed unless ``report`` is set.
    runs: str | None = None
    out: str = MISSING  # the result (JSON)
    episodes: int = 32  # held-out episodes, one batch (the converged study's 32)
    seed: int = HELD_OUT_SEED  # their episode seed (the studies' held-out seed)
    checkpoint: str = "latest"  # the evaluated checkpoint of each run, as the studies evaluate it
    device: str = "cpu"  # "cpu" | "cuda" | "cuda:N" | "auto"
    threads: int = 1  # torch threads
    # The study's store folder: every policy's per-episode rewards are checked against its records
    # there; null (or a folder that does not exist): no check.
    store: str | None = None
    # Settings of the MPC planner (fields of uavbls.policies.planner.MpcConfig) over its defaults, each
    # added by name: +planner.horizon=3 +planner.samples=4 (the tests' small planner); empty: the defaults.
    planner: dict[str, Any] = field(default_factory=dict)
    report: str | None = None  # a result (JSON): only print the doc's tables of it, analyse nothing

    def __post_init__(self) -> None:
        require(self.episodes >= 1, "episodes", self.episodes, "must be an integer >= 1")
        require(self.threads >= 1, "threads", self.threads, "must be an integer >= 1")
        require(0 <= self.seed < 2**63, "seed", self.seed, "must be an integer in [0, 2^63)")
        require_device(self.device)
        if self.report is not None:
            require(Path(self.report).is_file(), "report", self.report, "must be a result JSON (no such file)")
            return
        require(self.runs is not None, "runs", self.runs, "must name a folder of training runs (or set report)")
        assert self.runs is not None
        runs = Path(self.runs)
        why = " (it is a file)" if runs.is_file() else " (it does not exist)"
        require(runs.is_dir(), "runs", self.runs, "must be a folder of training runs" + why)


@dataclass
class RecipeScreenConfig:
    """Arguments of the recipe screen (``conf/recipe_screen/recipe_screen.yaml``, which sets its paths):
    training recipes (the command's candidates, each a few overrides of the README's command) trained
    on every seed and scored on tuning episodes that no reported number uses."""

    candidates: list[str] | None = None  # the candidates screened, by name; null: every one of them
    seeds: list[int] = field(default_factory=lambda: [0, 1])  # each candidate trains once per seed
    frames: int = 409_600  # each run's frame budget (the README's command)
    episodes: int = 16  # tuning episodes of each run's final evaluation (seed + the tuning offset)
    jobs: int = 2  # joblib lanes, one torch thread each
    work_dir: str = "outputs/recipe_screen"  # run folders (<candidate>_s<seed>) and the plan; not in git
    out: str = MISSING  # the screen's record (JSON); candidates of earlier calls at the same budget stay in it

    def __post_init__(self) -> None:
        if self.candidates is not None:
            require(len(self.candidates) > 0, "candidates", self.candidates, "must name one, or be null for all")
        require(len(self.seeds) > 0, "seeds", self.seeds, "must name at least one seed")
        require(all(s >= 0 for s in self.seeds), "seeds", self.seeds, "must be integers >= 0")
        require(self.frames >= 1, "frames", self.frames, "must be an integer >= 1")
        require(self.episodes >= 1, "episodes", self.episodes, "must be an integer >= 1")
        require(self.jobs >= 1, "jobs", self.jobs, "must be an integer >= 1")


@dataclass
class FleetStudyConfig:
    """Arguments of the fleet study (``conf/fleet/fleet_study.yaml``, which sets its paths): every
    fleet baseline at each number of UAVs and sensors on the paper's area, on the same held-out
    episodes, each cell a record of the store (docs/fleet.md)."""

    n_uavs: list[int] = field(default_factory=lambda: [1, 2, 3, 4])  # K, the fleet sizes compared
    n_sensors: list[int] = field(default_factory=lambda: [20, 40])  # N of each scenario
    # The non-learning cells: fleet baselines (uavbls.policies.fleet: tour, greedy, random, hover) and the
    # planner settings of `planners`, by name.
    baselines: list[str] = field(default_factory=lambda: ["tour", "greedy", "random", "mpc", "mpc_tour"])
    # The planner over the joint action (uavbls.policies.planner) under each name: its settings besides
    # its defaults. mpc_tour is seeded by the split Tour, so its candidates start from the Tour's plan.
    planners: dict[str, dict[str, Any]] = field(
        default_factory=lambda: {"mpc": {}, "mpc_tour": {"seed_policy": "tour"}}
    )
    episodes: int = 16  # held-out episodes per cell (seed eval_seed, the studies' HELD_OUT_SEED)
    eval_seed: int = HELD_OUT_SEED
    # The learner cells: each learner (a key of learner_variants) trained once per seed at each (K, N) of
    # learner_cells, through the study jobs and the store like a Fig. 2 run, and scored by its final
    # policy on the cells' held-out episodes. [] trains none.
    learners: list[str] = field(
        default_factory=lambda: ["masac", "masac_nstep3", "mappo", "mappo_sb3_schedule", "masac_tour", "masac_pp"]
    )
    # Each learner's uavbls.train overrides, its algo= first (one of uavbls.algos.FLEET_ALGORITHMS); each
    # has a golden run (uavbls/study/golden.json) that retires its records when its numbers move.
    learner_variants: dict[str, list[str]] = field(
        default_factory=lambda: {
            "mappo": ["algo=mappo"],
            "ippo": ["algo=ippo"],
            "masac": ["algo=masac"],
            "isac": ["algo=isac"],
            # the paper's agent per UAV: SAC, prioritized replay and the Performer over sensor and UAV tokens
            "masac_pp": ["algo=masac", "replay=prioritized", "model.actor=performer", "model.tokens=sensors"],
            # MASAC whose warm-up is one noisy split-Tour episode per env instead of random actions
            "masac_tour": ["algo=masac", "algo.warmup_policy=tour", "algo.init_random_frames=51_200"],
            # MASAC with SAC's parallel 3-step returns (each UAV's rewards summed; its regime keeps 1)
            "masac_nstep3": ["algo=masac", "algo.n_step=3"],
            # MAPPO on Stable-Baselines3's PPO schedule (8 envs × 2048-slot rollouts, 10 epochs of minibatches of
            # 64), the schedule on which the single-UAV PPO reached 115 % of the planner (docs/algorithms.md), to
            # 1 048 576 frames: 160 gradient steps per 1 024 frames where the parallel MAPPO takes 1
            "mappo_sb3_schedule": [
                "algo=mappo",
                "train.n_envs=8",
                "algo.frames_per_batch=16_384",
                "algo.minibatch_size=64",
                "algo.epochs=10",
                "train.total_frames=1_048_576",
                "train.eval_every_frames=65_536",
                "train.checkpoint_every_frames=262_144",
            ],
        }
    )
    learner_cells: list[list[int]] = field(default_factory=lambda: [[2, 20], [3, 20]])  # [K, N] pairs
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    train_overrides: list[str] = field(default_factory=list)  # given to every learner run (e.g. a budget)
    work_dir: str = MISSING  # where the learner runs train and log (outside the repository)
    jobs: int = 1  # joblib lanes for the learner runs, one torch thread each
    allow_dirty: bool = False  # train from a tree with uncommitted changes (its records then say +dirty)
    store_dir: str = MISSING  # the study's folder of the results store (committed)
    out: str = MISSING  # the study's summary (JSON); its figures go to figures_dir
    figures_dir: str = MISSING
    store_only: bool = False  # evaluate nothing: the summary from the records the store holds (the rest pending)

    def __post_init__(self) -> None:
        require(
            len(self.n_uavs) > 0 and all(k >= 1 for k in self.n_uavs), "n_uavs", self.n_uavs, "must be integers >= 1"
        )
        require(
            len(self.n_sensors) > 0 and all(n >= 1 for n in self.n_sensors),
            "n_sensors",
            self.n_sensors,
            "must be integers >= 1",
        )
        from uavbls.policies.fleet import FLEET_BASELINES

        known = [*FLEET_BASELINES, *self.planners]
        unknown = [b for b in self.baselines if b not in known]
        require(not unknown, "baselines", self.baselines, f"must be among {', '.join(known)}")
        from uavbls.policies.planner import MpcConfig

        for name, settings in self.planners.items():
            require(name not in FLEET_BASELINES, f"planners.{name}", settings, "must not take a fleet baseline's name")
            try:
                MpcConfig(**settings)
            except (TypeError, ValueError) as error:
                require(False, f"planners.{name}", settings, f"is not a planner setting ({error})")
        require(self.episodes >= 1, "episodes", self.episodes, "must be an integer >= 1")
        from uavbls.algos import FLEET_ALGORITHMS

        unknown = [name for name in self.learners if name not in self.learner_variants]
        require(not unknown, "learners", self.learners, f"must be among {', '.join(self.learner_variants)}")
        for name, overrides in self.learner_variants.items():
            algo = overrides[0].removeprefix("algo=") if overrides and overrides[0].startswith("algo=") else None
            require(
                algo in FLEET_ALGORITHMS,
                f"learner_variants.{name}",
                overrides,
                f"must start with algo=<{'|'.join(FLEET_ALGORITHMS)}>",
            )
        require(
            all(len(cell) == 2 and cell[0] >= 1 and cell[1] >= 1 for cell in self.learner_cells),
            "learner_cells",
            self.learner_cells,
            "must be [K, N] pairs of integers >= 1",
        )
        require(len(self.seeds) > 0 and all(s >= 0 for s in self.seeds), "seeds", self.seeds, "must be integers >= 0")
        require(self.jobs >= 1, "jobs", self.jobs, "must be an integer >= 1")
        require(
            not any(o.startswith(("env.", "algo=", "seed=")) for o in self.train_overrides),
            "train_overrides",
            self.train_overrides,
            "must not set env.*, algo= or seed=: the cells (learner_cells), learners and seeds set them",
        )
