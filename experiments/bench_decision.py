"""Decision-time compute: one slot's decision of each Fig. 2 learner against the MPC planner's.

``python -m experiments.bench_decision [--rounds 8] [--studies ...] [--out experiments/results/bench_decision.json]``

[PLANNER] asks for the best learner "at or above the planner at a thousandth of its decision-time
compute". On each study's scenario (the paper's, on the paper state; the held-out one, 40
sensors on the rich state), with the study's 32 held-out episodes as one batch, it times

- each learner's decision two ways, weights as built (a forward pass costs the same whatever
  their values): its ``eval_policy`` in deterministic mode, as every evaluation calls it
  (TensorDict in and out, TorchRL's distribution module), and its bare network, observation
  tensor in, ``tanh`` of the mean out: what a deployed policy runs (checked to give the same
  action); learners whose networks are the same computation (the same modules, parameters and
  observations of the same shapes and dtypes: SAC, SAC+PER, TQC, PPO and its SB3-schedule
  variant share one MLP actor; SAC-PP, SAC+Performer and SAC-PP + Tour warm-up one Performer
  actor) are timed once, so that their ratios do not differ by the machine's noise
  (``timed_as`` names the one timed);
- the planner's decision at its defaults (``make_baseline("mpc", env)``): forking the batch
  into its samples and simulating them over its horizon, its iterations, on the same state.

The variants take turns (``uavbls.training.benchmarking.interleaved_ms``), one thread, so load on the
shared machine falls on all alike: the ratios are the result, not the milliseconds. The
learners' architectures are the studies' own (``conf/fig2/paper_fig2.yaml``'s variants under the
converged profile's overrides). ``docs/algorithms.md``'s learners-against-planner tables read the
ratios from the JSON. Each study's entry names the command and machine that measured it, and
``--studies`` re-measures only those, keeping the other studies' entries of ``--out``: ratios are
compared within a study, never across entries.
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections.abc import Callable
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp
from torchrl.modules import ProbabilisticActor

from uavbls.config.compose import compose_train_config
from uavbls.config.schema import to_config
from uavbls.policies.registry import make_baseline
from uavbls.study.config import HELD_OUT_SEED
from uavbls.study.plan import compose_fig2
from uavbls.training.benchmarking import BENCHMARK_DEFAULTS, interleaved_ms, machine_info, write_json

REPO = Path(__file__).resolve().parents[1]
EPISODE_SEED = HELD_OUT_SEED  # the episodes the timed state comes from
WARM_SLOTS = 10  # slots flown (by the planner) before timing, so the state is a mid-episode one
# Each study's scenario, as the overrides its runs train under, and its held-out episodes, the
# batch a decision is made for (conf/fig2/profile/*.yaml: train_overrides, observation, eval_episodes).
SCENARIOS = {
    "paper_fig2-converged-paper": (["regime=parallel", "env.observation=paper"], 32),
    "paper_fig2-converged-rich": (["regime=parallel", "env.observation=rich"], 32),
    "held_out-n40-rich": (["regime=parallel", "env.n_sensors=40", "env.observation=rich"], 32),
    "readme-default": (["env.n_sensors=20"], 8),
}


def variants() -> dict[str, list[str]]:
    """The Fig. 2 learners by id, each as its ``uavbls.train`` overrides."""
    spec = compose_fig2([]).variants
    return {name: list(v.overrides) for name, v in spec.items()}


def scenario(study: str, rounds: int, learners: list[str]) -> dict:
    from uavbls.training.builders import make_agent, make_env, resolve_choices, seed_everything

    scenario_overrides, episodes = SCENARIOS[study]
    env = None
    policies = {}
    overrides_of = variants()
    for name in learners:
        overrides = overrides_of[name]
        config = to_config(
            compose_train_config([*BENCHMARK_DEFAULTS, "train.progress=false", *scenario_overrides, *overrides])
        )
        seed_everything(0)
        choices = resolve_choices(config)
        learner_env = make_env(config, choices, batch_size=episodes, device="cpu", seed=0)
        policies[name] = (learner_env, make_agent(config, choices, learner_env, "cpu").eval_policy)
        env = env or make_env(
            to_config(compose_train_config([*BENCHMARK_DEFAULTS, *scenario_overrides])),
            resolve_choices(config),
            batch_size=episodes,
            device="cpu",
            seed=0,
        )
    assert env is not None
    planner = make_baseline("mpc", env)
    # Fly the planner a few slots, then time every decision on that one state; each learner sees
    # its own env's observation of the same episodes at the same slot (its own layout of it).
    td = env.reset(seed=EPISODE_SEED)
    states = {name: learner_env.reset(seed=EPISODE_SEED) for name, (learner_env, _) in policies.items()}
    with torch.no_grad():
        for _ in range(WARM_SLOTS):
            action = planner(td)["action"]
            td = step_mdp(env.step(td))
            for name, (learner_env, _) in policies.items():
                states[name] = step_mdp(learner_env.step(states[name].set("action", action)))
        state = env.base_env.save_state()
        planner.decisions = planner.slots_simulated = 0
        planner.seconds = 0.0

        def plan() -> None:
            env.base_env.load_state(state)  # every timed decision starts from the same slot
            planner(td.clone())

        runs = {"mpc": plan}
        timed_as: dict[str, str] = {}  # learner -> the learner whose identical network was timed
        for name, (_, policy) in policies.items():
            network, observation = bare_network(policy), states[name]["observation"]
            expected = deterministic(policy, states[name].clone())["action"]
            if not torch.allclose(network(observation), expected, atol=1e-6):
                raise RuntimeError(f"{name}: the bare network's action differs from eval_policy's")
            same = (
                n
                for n, t in timed_as.items()
                if n == t and same_network(policies[n][1], states[n], policy, states[name])
            )
            timed_as[name] = next(same, name)
            if timed_as[name] == name:
                runs[name] = lambda p=policy, s=states[name]: deterministic(p, s.clone())
                runs[f"{name}/network"] = lambda n=network, o=observation: n(o)
        times = interleaved_ms(runs, rounds, 1, warmup=1)
    planner_ms = statistics.median(times["mpc"])
    return {
        "episodes": episodes,
        "n_sensors": env.config.n_sensors,
        "planner": {
            "ms_per_decision": planner_ms,
            "slots_per_decision": planner.slots_simulated / max(planner.decisions, 1),
            "rounds_ms": times["mpc"],
        },
        "learners": {
            name: {
                "ms_per_decision": statistics.median(times[timed]),
                "network_ms_per_decision": statistics.median(times[f"{timed}/network"]),
                "planner_over_learner": planner_ms / statistics.median(times[timed]),
                "planner_over_network": planner_ms / statistics.median(times[f"{timed}/network"]),
                "rounds_ms": times[timed],
                "network_rounds_ms": times[f"{timed}/network"],
                **({"timed_as": timed} if timed != name else {}),
            }
            for name, timed in timed_as.items()
        },
    }


def same_network(a, a_state, b, b_state) -> bool:
    """Whether two policies run the same computation on their observations: the same modules, with
    parameters, buffers and observations of the same shapes and dtypes (the observation carries
    what no parameter shows, such as the number of stacked frames or of sensor tokens). Values do
    not change a forward pass's cost, so such learners share one timing rather than differ by the
    machine's noise."""

    def shapes(policy, state) -> list[tuple[str, tuple[int, ...], torch.dtype]]:
        named = [*policy.named_parameters(), *policy.named_buffers(), ("observation", state["observation"])]
        return [(key, tuple(value.shape), value.dtype) for key, value in named]

    return repr(a) == repr(b) and shapes(a, a_state) == shapes(b, b_state)


def deterministic(policy, td):
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        return policy(td)


def bare_network(policy) -> Callable[[torch.Tensor], torch.Tensor]:
    """The deterministic action of ``eval_policy`` as a plain function of the observation tensor:
    a stochastic actor's network (ProbabilisticActor: its first TensorDictModule) and ``tanh`` of
    its mean, or a deterministic actor's network as it is (TD3: it ends in its own ``Tanh``)."""
    if isinstance(policy, ProbabilisticActor):
        network = policy.module[0].module
        return lambda observation: torch.tanh(network(observation)[0])
    return policy.module


def earlier_studies(path: Path) -> dict[str, dict]:
    """The entries of an existing ``--out``, each with the command and machine that measured it
    (a file written before entries named their own takes its top-level ones)."""
    if not path.exists():
        return {}
    earlier = json.loads(path.read_text())
    shared = {key: earlier[key] for key in ("command", "machine") if key in earlier}
    return {study: {**shared, **entry} for study, entry in earlier.get("studies", {}).items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=8, help="timed decisions of each variant (median reported)")
    parser.add_argument("--out", type=Path, default=REPO / "experiments" / "results" / "bench_decision.json")
    parser.add_argument("--studies", nargs="+", choices=sorted(SCENARIOS), default=list(SCENARIOS))
    parser.add_argument("--learners", nargs="+", choices=sorted(variants()), default=list(variants()))
    args = parser.parse_args()
    torch.set_num_threads(1)
    command = f"python -m experiments.bench_decision --rounds {args.rounds} --studies {' '.join(args.studies)}" + (
        f" --learners {' '.join(args.learners)}" if args.learners != list(variants()) else ""
    )
    machine = machine_info("cpu")
    measured = {
        study: {"command": command, "machine": machine, **scenario(study, args.rounds, args.learners)}
        for study in args.studies
    }
    record = {"studies": {**earlier_studies(args.out), **measured}}
    header = f"{'study':28s} {'policy':14s} {'ms/decision':>12s} {'planner/policy':>15s} {'network ms':>11s} {'planner/network':>16s}"
    print(header)
    for study, result in measured.items():
        print(f"{study:28s} {'mpc':14s} {result['planner']['ms_per_decision']:12.1f}")
        for name, row in result["learners"].items():
            print(
                f"{study:28s} {name:14s} {row['ms_per_decision']:12.3f} {row['planner_over_learner']:15.0f} "
                f"{row['network_ms_per_decision']:11.4f} {row['planner_over_network']:16.0f}"
            )
    write_json(args.out, record)


if __name__ == "__main__":
    main()
