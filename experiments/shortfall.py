"""Why the learners fall short of the planner: a diagnostic on the study's own held-out episodes.

``python -m experiments.shortfall runs=/work/studies/paper_fig2-converged-paper/runs out=experiments/results/shortfall_paper.json``

(config: ``conf/shortfall/shortfall.yaml``, every field documented in ``uavbls.study.config.ShortfallConfig``;
a value out of range, or a ``runs`` folder that does not exist, is refused in one line naming the field)

Every finished run folder under ``runs`` (one with ``eval_summary.json`` and a ``latest``
checkpoint; named ``<variant>_s<seed>-<key>`` by the study) is reloaded as ``uavbls.evaluate``
reloads it (its ``config.yaml``, networks and observation transforms) and its deterministic policy
is rolled out on the study's held-out episodes (32 episodes of seed 20 250 702, the evaluated
checkpoint ``latest``: experiments/paper_fig2.py, conf/fig2/profile/converged.yaml). The MPC planner
at its defaults, the Tour and Greedy (P_max) are rolled out on the same episodes of the same env
config. Per policy, each a mean over the episodes (and per learner variant the mean, standard
deviation, min and max over its seeds), it measures:

(a) **reward terms**, summed over the episode: −α·E/E_ref (``terms/energy``), β·D/D_ref
    (``terms/data``), γ·F (``terms/fairness``) and the boundary penalty r^P (``terms/boundary``),
    the weights read from the env config; they sum to the episode reward (``terms/residual``);
(b) **outlying sensors**: each sensor's share of its own generated data that was collected
    (generated = collected + left in its queue at the end), grouped into quartiles of the sensor's
    distance from the UAV's start (``by_start/q1`` nearest … ``q4`` farthest; from the area's centre
    too, ``by_centre/...``); its harvested energy relative to the episode's mean (what the Jain
    fairness is computed on); the share of sensors that got < 5 % of their data (``starved``) and
    how many of them lie in each quartile, and the share never charged at all; the bits collected
    per quartile (so the data term's gap can be placed on the map); and per sensor, its mean share
    and, per learner variant, how many seeds left it below 5 %;
(c) **the horizon**: data collected in the first and the second half of the episode and per
    quarter, and the fairness term per quarter (the last against the first);
(d) **flight and radiation**: distance flown, mean speed, slots hovering (moving less than
    1 m/s), slots whose move was clipped at the boundary (the env's ``out_of_area``), mean transmit
    power, propulsion and charging energy, slots that collected any data and slots that charged
    any sensor, the farthest point from the start;
(e) **gap to the planner** per reward term: planner's term − policy's term, and each term's
    share of the reward gap; and, sensor by sensor on the same episodes, the share of the data gap
    at the sensors the policy starves, and what each collects of the data of the sensors it serves.

The rewards of every policy are checked against the study's records in the results store
(``store``; ``store=null``: no check): the same episodes give the same per-episode rewards.
``report=<json>`` prints the tables of docs/algorithms.md ("Why the learners fall short of the
planner") from a result. CPU by default (``device``), one torch thread (``threads``); the planner's
settings over its defaults in ``planner`` (``+planner.horizon=3 +planner.samples=4``, for tests).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from uavbls.conf import CONF_DIR

from uavbls.config.schema import to_config
from uavbls.config.schemas import register_configs
from uavbls.config.validation import ConfigError
from uavbls.envs import UavBlsEnv, unwrap
from uavbls.policies.registry import PLANNER, make_baseline
from uavbls.policies.scoring import rollout
from uavbls.study.config import HELD_OUT_SEED, ShortfallConfig
from uavbls.study.plan import compose_fig2
from uavbls.study.store import git_commit, parse_run_folder_name

REPO = Path(__file__).resolve().parents[1]
register_configs()
EPISODES, EVAL_SEED, CHECKPOINT = 32, HELD_OUT_SEED, "latest"  # the converged study's held-out episodes
STARVED_SHARE = 0.05  # a sensor that got less than this share of its generated data is "starved"
HOVER_SPEED_M_S = 1.0  # a slot whose move is slower than this counts as hovering
TERMS = ("energy", "data", "fairness", "boundary")
# The non-learning policies: (id, label, baseline name, constructor arguments), as the study builds them.
BASELINES = (
    (PLANNER, "MPC planner", "mpc", {}),
    ("tour", "Tour", "tour", {}),
    ("greedy_full", "Greedy (P_max)", "greedy", {"power": "full"}),
)
# A reward gap this small, as a share of the planner's reward, is not split into its terms: each
# share would be the difference of two large terms over a near-zero gap (noise over noise).
SPLIT_GAP_OVER = 0.05


def variant_label(variant: str) -> str:
    """The study's label of a variant (conf/fig2/paper_fig2.yaml), or its id."""
    variants = compose_fig2([]).variants
    return variants[variant].label if variant in variants else variant


# ---------------------------------------------------------------------------- measuring one rollout
def reward_terms(env, trajectory) -> dict[str, torch.Tensor]:
    """Each reward term of every slot, (episodes, slots), from the env's per-slot metrics and the
    weights of its config: r = −α E/E_ref + β D/D_ref + γ F + r^P·out_of_area (eq. 11)."""
    config = unwrap(env).config
    rw, nxt = config.reward, trajectory["next"]
    return {
        "energy": -rw.alpha * nxt["energy_J"].double() / config.energy_ref_J,
        "data": rw.beta * nxt["data_bits"].double() / rw.data_ref_bits,
        "fairness": rw.gamma * nxt["fairness"].double(),
        "boundary": rw.out_of_area_penalty * nxt["out_of_area"].double(),
    }


def sensor_positions_m(env, trajectory) -> torch.Tensor:
    """(episodes, N, 2) each episode's sensor map [m], read from its first observation (a
    resampled layout differs per episode, and the env has moved on to the next after the rollout)."""
    base = unwrap(env)
    frame = trajectory["observation"][:, 0, -base.layout.size :].double()
    return frame[..., base.layout.sensors].unflatten(-1, (base.n_sensors, 2)) * base.area_m.double()


def distance_quartiles(distance_m: torch.Tensor) -> torch.Tensor:
    """(episodes, N) quartile 0–3 of each sensor by its distance within its episode (0: nearest):
    ranks 0…N−1 cut into four groups of N/4 (sizes differing by at most one); every sensor in one."""
    n = distance_m.shape[-1]
    rank = distance_m.argsort(dim=-1, stable=True).argsort(dim=-1)
    return rank * 4 // n


def per_sensor(env, trajectory) -> dict[str, torch.Tensor]:
    """Per episode and sensor (episodes, N): collected and generated bits, collected share (nan
    when a sensor generated nothing), harvested energy [J] and the distances from start and centre."""
    base, nxt = unwrap(env), trajectory["next"]
    collected = nxt["collected_bits"].double().sum(dim=1)
    generated = collected + nxt["pending_bits"][:, -1].double()  # a queue starts empty: what is left was not collected
    share = torch.where(generated > 0, collected / generated.clamp_min(1e-12), torch.full_like(generated, torch.nan))
    harvested = nxt["harvested_power_W"].double().sum(dim=1) * base.config.slot_s
    xy = sensor_positions_m(env, trajectory)
    start = base.start_m.double()
    centre = base.area_m.double() / 2
    return {
        "collected_bits": collected,
        "generated_bits": generated,
        "share": share,
        "harvested_J": harvested,
        "distance_start_m": torch.linalg.vector_norm(xy - start, dim=-1),
        "distance_centre_m": torch.linalg.vector_norm(xy - centre, dim=-1),
    }


def quarters(slots: int) -> list[torch.Tensor]:
    return list(torch.tensor_split(torch.arange(slots), 4))


def measure(env, trajectory) -> dict[str, torch.Tensor]:
    """Every measurement of the module docstring, per episode: ``{name: (episodes,) float64}``."""
    base, nxt = unwrap(env), trajectory["next"]
    slot_s = base.config.slot_s
    reward = nxt["reward"].double().squeeze(-1)
    episodes, slots = reward.shape
    out: dict[str, torch.Tensor] = {"reward": reward.sum(-1)}
    # (a) reward terms
    terms = reward_terms(env, trajectory)
    for name, values in terms.items():
        out[f"terms/{name}"] = values.sum(-1)
    out["terms/residual"] = out["reward"] - sum(out[f"terms/{name}"] for name in TERMS)
    out["data_Mbit"] = nxt["data_bits"].double().sum(-1) / 1e6
    out["generated_Mbit"] = nxt["generated_bits"].double().sum(-1) / 1e6
    out["collected_share"] = out["data_Mbit"] / out["generated_Mbit"].clamp_min(1e-12)
    out["fairness_final"] = nxt["fairness"].double()[:, -1]
    # (b) sensors by distance
    sensors = per_sensor(env, trajectory)
    share, harvested = sensors["share"], sensors["harvested_J"]
    relative_energy = harvested / harvested.mean(-1, keepdim=True).clamp_min(1e-30)
    starved = (share < STARVED_SHARE).double()  # nan < x is False: a sensor with nothing generated is not starved
    out["starved"] = starved.mean(-1)
    out["never_charged"] = (harvested <= 0).double().mean(-1)
    for reference in ("start", "centre"):
        quartile = distance_quartiles(sensors[f"distance_{reference}_m"])
        for q in range(4):
            members = (quartile == q).double()
            counted = members * ~share.isnan()
            out[f"by_{reference}/q{q + 1}/collected_Mbit"] = (sensors["collected_bits"] * members).sum(-1) / 1e6
            out[f"by_{reference}/q{q + 1}/share"] = (torch.nan_to_num(share) * counted).sum(-1) / counted.sum(
                -1
            ).clamp_min(1)
            out[f"by_{reference}/q{q + 1}/energy_vs_mean"] = (relative_energy * members).sum(-1) / members.sum(-1)
            out[f"by_{reference}/q{q + 1}/starved"] = (starved * members).sum(-1) / members.sum(-1)
            out[f"by_{reference}/q{q + 1}/distance_m"] = (sensors[f"distance_{reference}_m"] * members).sum(
                -1
            ) / members.sum(-1)
    # (c) the horizon
    data_Mbit = nxt["data_bits"].double() / 1e6
    half = slots // 2
    out["horizon/data_first_half_Mbit"] = data_Mbit[:, :half].sum(-1)
    out["horizon/data_second_half_Mbit"] = data_Mbit[:, half:].sum(-1)
    out["horizon/second_half_of_data"] = out["horizon/data_second_half_Mbit"] / out["data_Mbit"].clamp_min(1e-12)
    for q, idx in enumerate(quarters(slots)):
        out[f"horizon/data_q{q + 1}_Mbit"] = data_Mbit[:, idx].sum(-1)
        out[f"horizon/fairness_term_q{q + 1}"] = terms["fairness"][:, idx].sum(-1)
    # (d) flight and radiation
    start = base.start_m.double().expand(episodes, 1, 2)
    path = torch.cat([start, nxt["uav_position"].double()], dim=1)
    step_m = torch.linalg.vector_norm(path.diff(dim=1), dim=-1)
    out["flight/distance_km"] = step_m.sum(-1) / 1e3
    out["flight/mean_speed_m_s"] = step_m.sum(-1) / (slots * slot_s)
    out["flight/hover_slots"] = (step_m / slot_s < HOVER_SPEED_M_S).double().sum(-1)
    out["flight/out_of_area_slots"] = nxt["out_of_area"].double().sum(-1)
    out["flight/mean_tx_power_W"] = nxt["tx_power_W"].double().mean(-1)
    out["flight/propulsion_kJ"] = nxt["energy_propulsion_J"].double().sum(-1) / 1e3
    out["flight/charging_kJ"] = nxt["energy_charging_J"].double().sum(-1) / 1e3
    out["flight/slots_collecting"] = (nxt["data_bits"] > 0).double().sum(-1)
    out["flight/slots_charging"] = (nxt["harvested_power_W"] > 0).any(dim=-1).double().sum(-1)
    out["flight/farthest_from_start_m"] = torch.linalg.vector_norm(path - start, dim=-1).amax(-1)
    return out


def sensor_table(env, trajectory) -> dict[str, list[float]]:
    """Per sensor, means over the episodes: its distances, collected share and relative energy."""
    sensors = per_sensor(env, trajectory)
    harvested = sensors["harvested_J"]
    relative = harvested / harvested.mean(-1, keepdim=True).clamp_min(1e-30)
    return {
        "distance_start_m": rounded(sensors["distance_start_m"].mean(0).tolist()),
        "distance_centre_m": rounded(sensors["distance_centre_m"].mean(0).tolist()),
        "share": rounded(torch.nanmean(sensors["share"], dim=0).tolist()),
        "energy_vs_mean": rounded(relative.mean(0).tolist()),
    }


def rounded(values, digits: int = 6):
    if isinstance(values, list):
        return [rounded(v, digits) for v in values]
    if isinstance(values, dict):
        return {k: rounded(v, digits) for k, v in values.items()}
    if isinstance(values, float):
        return float(f"{values:.{digits}g}") if np.isfinite(values) else None  # JSON has no nan
    return values


def summarise(per_episode: dict[str, torch.Tensor]) -> dict[str, float]:
    return {key: float(values.mean()) for key, values in per_episode.items()}


def score(env, policy, *, seed: int) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """One policy on the episodes of ``seed``: (its means, per-episode rewards and sensor table;
    its per-episode, per-sensor collected and generated bits, for :func:`against_planner`)."""
    start = time.perf_counter()
    trajectory = rollout(env, policy, seed=seed)
    per_episode = measure(env, trajectory)
    sensors = per_sensor(env, trajectory)
    result = {
        "metrics": rounded(summarise(per_episode), 8),
        "episode_reward": rounded(per_episode["reward"].tolist(), 8),
        "sensors": sensor_table(env, trajectory),
        "seconds": round(time.perf_counter() - start, 1),
    }
    return result, {k: sensors[k] for k in ("collected_bits", "generated_bits", "share")}


def against_planner(mine: dict[str, torch.Tensor], planner: dict[str, torch.Tensor]) -> dict[str, float]:
    """Where a policy's data gap lies, sensor by sensor on the same episodes (the arrivals do not
    depend on the actions, so both meet the same generated bits): the share of the gap at the
    sensors this policy starves, the planner's collected share there, and the share each collects
    of the data of the sensors this policy serves (the others)."""
    starved = mine["share"] < STARVED_SHARE  # (episodes, N)
    served = ~starved
    gap_bits = (planner["collected_bits"] - mine["collected_bits"]).sum(-1)
    at_starved = ((planner["collected_bits"] - mine["collected_bits"]) * starved).sum(-1)

    def share(collected: torch.Tensor, where: torch.Tensor) -> float | None:
        """Collected over generated bits, pooled over every episode's sensors ``where``."""
        generated = float((mine["generated_bits"] * where).sum())
        return float((collected * where).sum()) / generated if generated > 0 else None

    return {
        "same_generated_bits": bool(torch.allclose(mine["generated_bits"], planner["generated_bits"], rtol=1e-6)),
        "data_gap_at_starved_sensors": float(at_starved.sum() / gap_bits.sum()) if float(gap_bits.sum()) else None,
        "share_at_starved_sensors": share(mine["collected_bits"], starved),
        "planner_share_at_starved_sensors": share(planner["collected_bits"], starved),
        "share_at_served_sensors": share(mine["collected_bits"], served),
        "planner_share_at_served_sensors": share(planner["collected_bits"], served),
    }


# ---------------------------------------------------------------------------- the runs
def finished_runs(runs_dir: Path, checkpoint: str = CHECKPOINT) -> list[Path]:
    """The run folders under ``runs_dir`` that finished: an ``eval_summary.json`` and the checkpoint."""
    from uavbls.evaluate import checkpoint_path

    if not runs_dir.is_dir():
        raise SystemExit(f"runs={str(runs_dir)!r} is invalid: must be a folder of training runs")
    found = []
    for run_dir in sorted(p for p in runs_dir.iterdir() if p.is_dir()):
        if (run_dir / "eval_summary.json").is_file() and (run_dir / "config.yaml").is_file():
            try:
                if checkpoint_path(run_dir, checkpoint).exists():
                    found.append(run_dir)
            except Exception:  # no manifest of that checkpoint
                continue
    if not found:
        raise SystemExit(
            f"runs={str(runs_dir)!r} holds no finished run: a finished run folder has eval_summary.json, config.yaml "
            f"and a {checkpoint!r} checkpoint (a run still training has none of the first)"
        )
    return found


def run_identity(run_dir: Path) -> tuple[str, int | None, str | None]:
    """(variant, seed, key) from a study's folder name ``<variant>_s<seed>-<key>``."""
    parsed = parse_run_folder_name(run_dir.name)
    return (run_dir.name, None, None) if parsed is None else parsed


def load_learner(run_dir: Path, *, episodes: int, device: torch.device, checkpoint: str = CHECKPOINT):
    """(env, deterministic policy, env config) of a run folder, rebuilt as ``uavbls.evaluate`` does."""
    from uavbls.evaluate import check_compatible, checkpoint_path, with_env_overrides
    from uavbls.training.builders import load_run_config, make_agent, make_env, resolve_choices
    from uavbls.training.checkpoint import load_checkpoint

    config = with_env_overrides(load_run_config(run_dir), {})
    choices = resolve_choices(config)
    path = checkpoint_path(run_dir, checkpoint)
    state = load_checkpoint(path, map_location=device)
    check_compatible(config, choices.actor, state, path)
    env = make_env(config, choices, batch_size=episodes, device=device, seed=config.seed)
    agent = make_agent(config, choices, env, device)
    agent.load_state_dict(state["agent"])
    return env, agent.eval_policy, config.env, {"checkpoint": path.name, "frames": agent.frames}


def env_dict(env_config) -> dict[str, Any]:
    out = OmegaConf.to_container(OmegaConf.structured(env_config), resolve=True)
    assert isinstance(out, dict)
    return out


# ---------------------------------------------------------------------------- aggregation
def over_seeds(runs: list[dict[str, float | None]]) -> dict[str, dict[str, float | None]]:
    """Per metric: mean, standard deviation (ddof 1; 0 for one run), min and max over the runs that
    have it (a value of None, undefined for that run, is left out; ``runs`` counts the others)."""
    out = {}
    for key in runs[0]:
        values = np.array([float(r[key]) for r in runs if r[key] is not None], dtype=np.float64)
        if len(values) == 0:
            out[key] = {"mean": None, "std": None, "min": None, "max": None, "runs": 0}
            continue
        out[key] = {
            "mean": float(values.mean()),
            "std": float(values.std(ddof=1)) if len(values) > 1 else 0.0,
            "min": float(values.min()),
            "max": float(values.max()),
            "runs": len(values),
        }
    return rounded(out, 8)


def gap(reference: dict[str, float], policy: dict[str, float]) -> dict[str, float]:
    """Reference minus policy for the reward and each term, and each term's share of the reward gap."""
    out = {"reward": reference["reward"] - policy["reward"]}
    for name in TERMS:
        out[name] = reference[f"terms/{name}"] - policy[f"terms/{name}"]
    for name in TERMS:
        out[f"{name}_share"] = out[name] / out["reward"] if out["reward"] != 0 else None
    return out


def store_check(store: Path | None, name: str, key: str | None, rewards: list[float]) -> dict[str, Any]:
    """How this policy's per-episode rewards compare with the study's record of it in the store."""
    if store is None:
        return {"record": None}
    path = store / f"{name}.json"
    if not path.is_file():
        return {"record": None, "note": f"no {path.name} in the store"}
    record = json.loads(path.read_text())
    theirs = record["held_out"]["per_episode"]["episode_reward"]
    out: dict[str, Any] = {"record": str(path.relative_to(REPO) if path.is_relative_to(REPO) else path)}
    if key is not None:
        out["same_key"] = record.get("key") == key
    if len(theirs) != len(rewards):
        out["note"] = f"the record has {len(theirs)} episodes, not {len(rewards)}"
        return out
    out["max_abs_reward_difference"] = float(np.abs(np.array(theirs) - np.array(rewards)).max())
    return out


def analyse(
    runs: list[Path],
    *,
    episodes: int = EPISODES,
    seed: int = EVAL_SEED,
    checkpoint: str = CHECKPOINT,
    device: torch.device | str = "cpu",
    planner: dict[str, Any] | None = None,
    store: Path | None = None,
    log=print,
) -> dict[str, Any]:
    """The diagnostic's whole result (the JSON ``main`` writes) for the finished ``runs``."""
    device = torch.device(device)
    policies: dict[str, dict[str, Any]] = {}
    variants: dict[str, list[str]] = {}
    raw: dict[str, dict[str, torch.Tensor]] = {}
    env_config = None
    for run_dir in runs:
        variant, run_seed, key = run_identity(run_dir)
        env, policy, config, info = load_learner(run_dir, episodes=episodes, device=device, checkpoint=checkpoint)
        if env_config is None:
            env_config = config
        elif env_dict(config) != env_dict(env_config):
            raise SystemExit(f"{run_dir} was trained on another env than {runs[0]}: every policy must meet one")
        name = f"{variant}_s{run_seed}" if run_seed is not None else variant
        result, raw[name] = score(env, policy, seed=seed)
        result.update(kind="learner", variant=variant, seed=run_seed, run_dir=str(run_dir), **info)
        result["store"] = store_check(store, name, key, result["episode_reward"])
        policies[name] = result
        variants.setdefault(variant, []).append(name)
        log(f"{name}: reward {result['metrics']['reward']:+.1f} ({result['seconds']:.0f} s)")
    assert env_config is not None
    base = UavBlsEnv(env_config, batch_size=episodes, device=device, seed=0)  # as the study builds its baselines
    for baseline_id, label, name, kwargs in BASELINES:
        kwargs = {**kwargs, **(planner or {})} if baseline_id == PLANNER else kwargs
        policy = make_baseline(name, base, **kwargs)
        result, raw[baseline_id] = score(base, policy, seed=seed)
        result.update(kind="baseline", label=label, kwargs=kwargs)
        if hasattr(policy, "compute"):
            result["compute"] = rounded(policy.compute())
        result["store"] = store_check(store, f"baseline_{baseline_id}", None, result["episode_reward"])
        policies[baseline_id] = result
        log(f"{label}: reward {result['metrics']['reward']:+.1f} ({result['seconds']:.0f} s)")
    reference = policies[PLANNER]["metrics"]
    for name, result in policies.items():
        result["gap_to_planner"] = rounded(gap(reference, result["metrics"]), 8)
        result["against_planner"] = rounded(against_planner(raw[name], raw[PLANNER]), 8)
    by_variant = {}
    for variant, names in variants.items():
        by_variant[variant] = {
            "label": variant_label(variant),
            "runs": names,
            "metrics": over_seeds([policies[n]["metrics"] for n in names]),
            "gap_to_planner": over_seeds([policies[n]["gap_to_planner"] for n in names]),
            "against_planner": over_seeds([policies[n]["against_planner"] for n in names]),
            "sensors": {
                "share_mean": rounded(np.mean([policies[n]["sensors"]["share"] for n in names], axis=0).tolist()),
                "seeds_below_starved_share": np.sum(
                    [np.array(policies[n]["sensors"]["share"]) < STARVED_SHARE for n in names], axis=0
                ).tolist(),
            },
        }
    cfg = env_dict(env_config)
    return {
        "episodes": episodes,
        "eval_seed": seed,
        "checkpoint": checkpoint,
        "device": str(device),
        "env": cfg,
        "reward_weights": {
            "alpha": cfg["reward"]["alpha"],
            "beta": cfg["reward"]["beta"],
            "gamma": cfg["reward"]["gamma"],
            "energy_ref_J": env_config.energy_ref_J,
            "data_ref_bits": cfg["reward"]["data_ref_bits"],
            "out_of_area_penalty": cfg["reward"]["out_of_area_penalty"],
            "fairness_over": cfg["reward"]["fairness_over"],
        },
        "definitions": {
            "terms": "each reward term summed over the episode: energy = -alpha*E/E_ref, data = beta*D/D_ref, "
            "fairness = gamma*F[t], boundary = r^P*out_of_area; residual = reward - their sum",
            "share": "a sensor's collected bits / its generated bits (collected + left in its queue at the end)",
            "quartiles": "sensors ranked by distance within each episode, cut into four groups of N/4 (q1 nearest); "
            "by_start: from the UAV's start, by_centre: from the area's centre; share and starved are means over "
            "the quartile's sensors, energy_vs_mean its harvested energy over the episode's mean over all sensors",
            "starved": f"share of sensors with a collected share < {STARVED_SHARE}",
            "never_charged": "share of sensors that harvested no energy in the episode",
            "hover_slots": f"slots whose move was slower than {HOVER_SPEED_M_S} m/s",
            "gap_to_planner": "planner's value minus the policy's, per term; <term>_share = that term's gap / the reward gap",
            "against_planner": "per episode, sensor by sensor against the planner on the same episodes: "
            "data_gap_at_starved_sensors = (planner - policy) bits at the sensors the policy starves / all of the gap; "
            "(planner_)share_at_starved/served_sensors = collected / generated bits, pooled over every episode's "
            "sensors that the policy starves / serves (the others); None where there are none",
            "variants": "mean, std (ddof 1), min and max over the variant's seeds of each run's episode means",
        },
        "planner_overrides": planner or {},
        "policies": policies,
        "variants": by_variant,
    }


# ---------------------------------------------------------------------------- the doc's tables
def _rows(result: dict[str, Any]) -> list[tuple[str, dict[str, float], dict[str, float] | None]]:
    """(label, metric means, metric stds over seeds or None): the planner, the baselines, each variant."""
    policies = result["policies"]
    rows = [(spec[1], policies[spec[0]]["metrics"], None) for spec in BASELINES if spec[0] in policies]
    for variant in result["variants"].values():
        m = variant["metrics"]
        rows.append(
            (
                f"{variant['label']} ({len(variant['runs'])} seeds)",
                {k: v["mean"] for k, v in m.items()},
                {k: v["std"] for k, v in m.items()},
            )
        )
    return rows


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.0f} %"


def _against(result: dict[str, Any]) -> list[tuple[str, dict[str, float]]]:
    """(label, sensor-by-sensor comparison with the planner) of each baseline but the planner and
    each variant (means over its seeds); a starved sensor's own share is below 5 % by definition."""
    out = []
    for baseline_id, label, *_ in BASELINES:
        if baseline_id != PLANNER and baseline_id in result["policies"]:
            a = result["policies"][baseline_id]["against_planner"]
            if a["data_gap_at_starved_sensors"] is not None:
                out.append((label, a))
    for v in result["variants"].values():
        a = {k: x["mean"] for k, x in v["against_planner"].items()}
        if a["data_gap_at_starved_sensors"] is not None:
            out.append((f"{v['label']} ({len(v['runs'])} seeds)", a))
    return out


def _cell(means: dict[str, float], stds: dict[str, float] | None, key: str, fmt: str, scale: float = 1.0) -> str:
    text = format(means[key] * scale, fmt)
    return text + (f" ± {format(stds[key] * scale, fmt.lstrip('+'))}" if stds is not None else "")


def tables(result: dict[str, Any]) -> str:
    """The Markdown tables of docs/algorithms.md's section, every number from ``result``."""
    rows = _rows(result)
    planner = result["policies"][PLANNER]["metrics"]
    lines = [
        "| policy | reward | energy term | data term | fairness term | boundary term | reward gap to planner | "
        "share of the gap: energy / data / fairness / boundary |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for label, m, s in rows:
        g = gap(planner, m)
        if abs(g["reward"]) >= SPLIT_GAP_OVER * abs(planner["reward"]):
            shares = " / ".join(f"{100 * g[f'{t}_share']:.0f} %" for t in TERMS)
        else:
            shares = f"— (within {100 * SPLIT_GAP_OVER:.0f} % of the planner)" if g["reward"] else "—"
        lines.append(
            f"| {label} | {_cell(m, s, 'reward', '+.1f')} | {_cell(m, s, 'terms/energy', '+.1f')} | "
            f"{_cell(m, s, 'terms/data', '+.1f')} | {_cell(m, s, 'terms/fairness', '+.1f')} | "
            f"{_cell(m, s, 'terms/boundary', '+.1f')} | {g['reward']:+.1f} | {shares} |"
        )
    distances = " / ".join(f"{planner[f'by_centre/q{q}/distance_m']:.0f}" for q in range(1, 5))
    from_start = " / ".join(f"{planner[f'by_start/q{q}/distance_m']:.0f}" for q in range(1, 5))
    lines += [
        "",
        "| policy | collected share by distance from the centre: q1 (nearest) / q2 / q3 / q4 (farthest) | "
        "harvested energy / mean, q1 / q4 | sensors < 5 % of their data: all, in q4 | never charged | "
        "collected share by distance from the start: q1 / q2 / q3 / q4 |",
        "|---|---|---|---|---:|---|",
    ]
    n = result["env"]["n_sensors"]
    q4_size = sum(1 for rank in range(n) if rank * 4 // n == 3) / n  # the farthest quartile's share of the sensors
    for label, m, _ in rows:
        by_centre = " / ".join(f"{100 * m[f'by_centre/q{q}/share']:.0f} %" for q in range(1, 5))
        by_start = " / ".join(f"{100 * m[f'by_start/q{q}/share']:.0f} %" for q in range(1, 5))
        lines.append(
            f"| {label} | {by_centre} | {m['by_centre/q1/energy_vs_mean']:.2f} / {m['by_centre/q4/energy_vs_mean']:.2f} | "
            f"{100 * m['starved']:.0f} %, {100 * m['by_centre/q4/starved'] * q4_size:.0f} % | {100 * m['never_charged']:.0f} % | "
            f"{by_start} |"
        )
    lines += [
        "",
        f"(Mean distance of each quartile's sensors from the centre: {distances} m; from the start: {from_start} m. "
        '"in q4": sensors that are both starved and in the farthest quartile from the centre, as a share of all sensors.)',
        "",
    ]
    lines += [
        "| policy | of its data gap to the planner, at the sensors it starves | collected of the data of the sensors "
        "it starves: policy / planner | of the sensors it serves: policy / planner |",
        "|---|---:|---|---|",
    ]
    for label, a in _against(result):
        lines.append(
            f"| {label} | {_pct(a['data_gap_at_starved_sensors'])} | "
            f"{_pct(a['share_at_starved_sensors'])} / {_pct(a['planner_share_at_starved_sensors'])} | "
            f"{_pct(a['share_at_served_sensors'])} / {_pct(a['planner_share_at_served_sensors'])} |"
        )
    lines.append("")
    # the sensors farthest from the centre, one by one
    sensors = result["policies"][PLANNER]["sensors"]
    n = len(sensors["distance_centre_m"])
    far = sorted(range(n), key=lambda i: -sensors["distance_centre_m"][i])[: max(1, n // 4)]
    header = " | ".join(
        f"sensor {i} ({sensors['distance_centre_m'][i]:.0f} m / {sensors['distance_start_m'][i]:.0f} m)" for i in far
    )
    lines += [
        f"| collected share (seeds below 5 %) | {header} |",
        "|---|" + "---|" * len(far),
    ]
    for baseline_id, label, *_ in BASELINES:
        if baseline_id in result["policies"]:
            share = result["policies"][baseline_id]["sensors"]["share"]
            lines.append(f"| {label} | " + " | ".join(f"{100 * share[i]:.0f} %" for i in far) + " |")
    for v in result["variants"].values():
        share, below = v["sensors"]["share_mean"], v["sensors"]["seeds_below_starved_share"]
        cells = " | ".join(f"{100 * share[i]:.0f} % ({below[i]} of {len(v['runs'])})" for i in far)
        lines.append(f"| {v['label']} | {cells} |")
    lines += [
        "",
        "(Each sensor's distance from the centre / from the start in the header.)",
        "",
        "| policy | data, 1st half / 2nd half [Mbit] | data per quarter [Mbit] | fairness term, 1st / last quarter | "
        "slots collecting | distance flown [km] | hovering slots | clipped at the boundary | mean P_w [W] |",
        "|---|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for label, m, _ in rows:
        per_quarter = " / ".join(f"{m[f'horizon/data_q{q}_Mbit']:.0f}" for q in range(1, 5))
        lines.append(
            f"| {label} | {m['horizon/data_first_half_Mbit']:.0f} / {m['horizon/data_second_half_Mbit']:.0f} | "
            f"{per_quarter} | {m['horizon/fairness_term_q1']:.1f} / {m['horizon/fairness_term_q4']:.1f} | "
            f"{m['flight/slots_collecting']:.0f} | {m['flight/distance_km']:.2f} | {m['flight/hover_slots']:.0f} | "
            f"{m['flight/out_of_area_slots']:.1f} | {m['flight/mean_tx_power_W']:.2f} |"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------------- the CLI
@hydra.main(config_path=str(CONF_DIR / "shortfall"), config_name="shortfall", version_base="1.3")
def main(cfg: DictConfig) -> dict[str, Any] | None:
    """The CLI; called with a composed config (``conf/shortfall``) it runs in-process (tests)."""
    try:
        args = to_config(cfg, ShortfallConfig)
    except ConfigError as error:
        raise SystemExit(f"shortfall: {error}") from None
    if args.report is not None:
        print(tables(json.loads(Path(args.report).read_text())))
        return None
    assert args.runs is not None
    torch.set_num_threads(args.threads)
    runs = finished_runs(Path(args.runs), args.checkpoint)
    print(f"{len(runs)} finished runs under {args.runs}: {', '.join(r.name for r in runs)}", flush=True)
    start = time.perf_counter()
    store = None if args.store is None else Path(args.store)
    with torch.no_grad():  # a scoped switch: main() is also called in-process (tests)
        result = analyse(
            runs,
            episodes=args.episodes,
            seed=args.seed,
            checkpoint=args.checkpoint,
            device=args.device,
            planner=dict(args.planner),
            store=store if store is not None and store.is_dir() else None,
            log=lambda line: print(line, flush=True),
        )
    typed = HydraConfig.get().overrides.task if HydraConfig.initialized() else []  # the command as typed
    result = {
        "command": " ".join(["python -m experiments.shortfall", *typed]),
        "commit": git_commit(REPO),
        "threads": args.threads,
        "seconds": round(time.perf_counter() - start, 1),
        **result,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(tables(result))
    print(f"Wrote {out}")
    return result


if __name__ == "__main__":
    main()
