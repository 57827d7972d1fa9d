"""A model-predictive planner on the true simulator: ``make_baseline("mpc", env, ...)``.

At every slot the planner copies the evaluated batch's state (``UavBlsEnv.save_state``), forks
each episode into ``samples`` rows of a planning env and scores candidate action sequences of
``horizon`` slots by their simulated reward, ``iterations`` times, each time moving its plan
toward the best candidates (MPPI weights, or the mean of CEM elites). Then it executes the first
action of the best sequence found and keeps the rest, shifted, as the next slot's starting plan.

- **Noise is smooth:** candidates perturb the plan with AR(1) noise along the horizon
  (``noise_smoothing`` = ρ), so a candidate is a gently bending path, not a jerk every slot
  (white noise flies costly paths, by eq. 10's speed term).
- **Futures:** the planning env draws its own traffic and fading, common to every candidate of an
  episode (common random numbers: candidates are compared on the same future), fresh at every
  decision. ``hindsight=True`` hands it the evaluated env's own random stream instead: it then
  knows each episode's true arrivals and fading, a reference no causal policy can reach.
- **Seeding:** ``seed_policy`` (a baseline name such as ``"tour"``, or any TensorDict policy, for
  example a trained agent's ``eval_policy``) is rolled out over the horizon at every decision,
  and its sequence is a candidate and the first plan; planning on top of a learned policy is one
  argument.

- **Fleets:** on a :class:`~uavbls.envs.fleet.FleetEnv` a candidate is the joint action of all K
  UAVs (``("agents", "action")`` ``[K, 3]`` per slot), scored by the fleet's team reward, and the
  seed policy is a fleet baseline (``"tour"``: the split Tour); with K = 1 it plans exactly as on
  the single-UAV env.

It reports its decision-time compute: ``slots_simulated`` and ``seconds`` over ``decisions``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import torch
from tensordict import TensorDict, TensorDictBase

from uavbls.config.validation import Choice, convert_choices
from uavbls.envs.fleet import GROUP, FleetEnv
from uavbls.envs.uav_bls import SimulatorState, UavBlsEnv, unwrap
from uavbls.policies.baselines import BaselinePolicy, make_heuristic
from uavbls.policies.fleet import make_fleet_baseline


class PlanMethod(Choice):
    """How the planner refines its sampled plans each iteration."""

    cem = "cem"
    mppi = "mppi"


@dataclass(frozen=True)
class MpcConfig:
    """The planner's settings. The defaults are the best of the planner's tuning sweep on its
    tuning episodes (tune_mpc.json among the repository's results, docs/algorithms.md)."""

    horizon: int = 20  # slots each candidate sequence looks ahead
    samples: int = 64  # candidate sequences per episode and iteration
    iterations: int = 2  # refinements of the plan per decision
    noise_std: float = 0.5  # std of the perturbation of each action component (actions in [-1, 1])
    noise_smoothing: float = 0.8  # AR(1) coefficient ρ of the perturbation along the horizon (0: white)
    method: PlanMethod = PlanMethod.cem  # cem: the mean of the elites; mppi: exponential weights over all samples
    elites: int = 8  # CEM: the best candidates the plan moves to
    temperature: float = 0.5  # MPPI: λ, in units of the candidates' reward spread
    seed_policy: str | None = None  # a baseline rolled out as a candidate and the first plan ("tour"); None: none
    # slots the seed policy carries every candidate on past the horizon, so that a candidate is
    # scored by where it leaves the episode (the rollout algorithm), not by its horizon alone
    tail: int = 0
    hindsight: bool = False  # plan on the evaluated env's own random stream (knows the future)
    seed: int = 0  # the planner's own random stream (its noise and its sampled futures)

    def __post_init__(self) -> None:
        if not isinstance(self.tail, int) or self.tail < 0:
            raise ValueError(f"mpc tail={self.tail!r} is invalid: must be an integer >= 0")
        for name in ("horizon", "samples", "iterations", "elites"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"mpc {name}={value!r} is invalid: must be an integer >= 1")
        if self.elites > self.samples:
            raise ValueError(f"mpc elites={self.elites} is invalid: must be <= samples={self.samples}")
        if not 0.0 <= self.noise_smoothing < 1.0:
            raise ValueError(f"mpc noise_smoothing={self.noise_smoothing!r} is invalid: must be in [0, 1)")
        if self.noise_std < 0 or self.temperature <= 0:
            raise ValueError("mpc noise_std must be >= 0 and temperature > 0")
        convert_choices(self, "mpc")


class MpcPolicy(BaselinePolicy):
    """Receding-horizon sampling planner on the true simulator (see the module docstring)."""

    def __init__(self, env, seed_policy: str | object | None = None, **settings):
        super().__init__(env)
        self.env = unwrap(env)
        # A fleet's candidate is the joint action of its K UAVs; one UAV's, its three components.
        fleet = isinstance(self.env, FleetEnv)
        self.action_key = (GROUP, "action") if fleet else "action"
        self.observation_key = (GROUP, "observation") if fleet else "observation"
        self.action_shape: tuple[int, ...] = (self.env.n_uavs, 3) if fleet else (3,)
        self._heuristic = make_fleet_baseline if fleet else make_heuristic
        self.in_keys = [self.observation_key]
        self.out_keys = [self.action_key]
        custom = seed_policy if seed_policy is not None and not isinstance(seed_policy, str) else None
        self.settings = MpcConfig(seed_policy="custom" if custom is not None else seed_policy, **settings)
        if isinstance(seed_policy, str):  # the seed's progress (the Tour's next stop) is carried with the episode
            keys = self._heuristic(seed_policy, env).out_keys
            self.out_keys = [self.action_key, *(k for k in keys if k != self.action_key)]
        self._custom_seed = custom
        self._rng = torch.Generator(device=self.device).manual_seed(self.settings.seed)
        self._plan: torch.Tensor | None = None
        self._plan_length = 0  # slots of the plan that are its own; the rest follow the seed policy
        self._sim: UavBlsEnv | None = None
        self._seed_sim: UavBlsEnv | None = None
        self._seed: object | None = None
        self._tail_policy: object | None = None
        self.decisions = self.slots_simulated = 0
        self.seconds = 0.0

    def compute(self) -> dict[str, float]:
        """Decision-time compute so far: slots simulated and seconds per decision."""
        n = max(self.decisions, 1)
        return {
            "decisions": self.decisions,
            "slots_per_decision": self.slots_simulated / n,
            "seconds_per_decision": self.seconds / n,
            **{f"mpc/{k}": v for k, v in asdict(self.settings).items()},
        }

    # ------------------------------------------------------------------ pieces
    def _envs(self, episodes: int) -> tuple[UavBlsEnv, UavBlsEnv]:
        if self._sim is None or self._sim.batch_size[0] != episodes * self.settings.samples:
            config, simulator = self.env.config, type(self.env)  # a fleet plans on a fleet
            self._sim = simulator(config, batch_size=episodes * self.settings.samples, device=self.device)
            self._seed_sim = simulator(config, batch_size=episodes, device=self.device)
            if self._custom_seed is not None:
                self._seed = self._tail_policy = self._custom_seed
            elif self.settings.seed_policy is not None:
                self._seed = self._heuristic(self.settings.seed_policy, self._seed_sim)
                self._tail_policy = self._heuristic(self.settings.seed_policy, self._sim)
        assert self._seed_sim is not None
        return self._sim, self._seed_sim

    def _future(self, state: SimulatorState) -> torch.Tensor:
        """The random stream the planning envs simulate with at this decision."""
        if self.settings.hindsight:
            return state.rng
        fresh = torch.Generator(device=self.device)
        fresh.manual_seed(int(torch.randint(2**62, (1,), generator=self._rng)))
        return fresh.get_state()

    def _smooth_noise(self, episodes: int) -> torch.Tensor:
        s = self.settings
        white = torch.randn(episodes, s.samples, s.horizon, *self.action_shape, generator=self._rng, device=self.device)
        rho, scale = s.noise_smoothing, (1.0 - s.noise_smoothing**2) ** 0.5
        noise = torch.empty_like(white)
        noise[:, :, 0] = white[:, :, 0]
        for t in range(1, s.horizon):
            noise[:, :, t] = rho * noise[:, :, t - 1] + scale * white[:, :, t]
        return noise * s.noise_std

    def _broadcast(self, mask: torch.Tensor) -> torch.Tensor:
        """``mask`` with one trailing unit dim per action dim, to select whole actions."""
        return mask.view(*mask.shape, *(1,) * len(self.action_shape))

    def _team_reward(self, step: TensorDictBase) -> torch.Tensor:
        """A step's reward per row: one UAV's, or the mean of a fleet's UAVs' (with the team reward
        each UAV's is the fleet's eq. 11)."""
        if self.action_key == "action":
            return step["reward"].squeeze(-1)
        return step[GROUP, "reward"].squeeze(-1).mean(dim=-1)

    def _returns(
        self,
        sim: UavBlsEnv,
        state: SimulatorState,
        actions: torch.Tensor,
        lengths: torch.Tensor,
        progress: TensorDictBase | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Each candidate's simulated reward and the actions it took: its own for its first
        ``lengths`` slots, then the seed policy's, through the horizon and the tail (slots past
        the episode's end count 0). The seed policy shadows every candidate from the start, so
        its progress (the Tour's next stop) is where that candidate left it; a candidate of
        length 0 is exactly the seed policy, and the shifted best plan exactly its continuation."""
        episodes, samples, horizon = actions.shape[:3]
        rows = episodes * samples
        sim.load_state(state.fork(samples))
        flat, own = actions.reshape(rows, horizon, *self.action_shape), lengths.reshape(rows)
        total = torch.zeros(rows, device=self.device)
        taken = flat.clone()
        shadow = self._tail_policy
        td = TensorDict({}, batch_size=sim.batch_size)
        if shadow is not None:
            if progress is not None:
                td.set(
                    "baseline", progress.apply(lambda x: x.repeat_interleave(samples, dim=0), batch_size=sim.batch_size)
                )
            td.set(self.observation_key, sim.observe())
            td.set("pending_bits", sim.queue_bits.clone())
        simulated = 0
        for t in range(horizon + (self.settings.tail if shadow is not None else 0)):
            alive = sim.slot < sim.config.horizon_slots
            if t >= horizon and not bool(alive.any()):
                break
            if shadow is not None:
                td = shadow(td)
                seeded = td.get(self.action_key)
                action = seeded if t >= horizon else torch.where(self._broadcast(t < own), flat[:, t], seeded)
            else:
                action = flat[:, t]
            if t < horizon:
                taken[:, t] = action
            out = sim._step(TensorDict({self.action_key: action}, batch_size=sim.batch_size))
            total += self._team_reward(out) * alive
            simulated += 1
            if shadow is not None:
                td.set(self.observation_key, out.get(self.observation_key))
                td.set("pending_bits", out["pending_bits"])
        self.slots_simulated += rows * simulated
        return total.view(episodes, samples), taken.view(episodes, samples, horizon, *self.action_shape)

    def _seed_plan(self, td: TensorDictBase, state: SimulatorState) -> torch.Tensor:
        """The seed policy's own actions over the horizon from here, and its progress in ``td``."""
        _, seed_sim = self._envs(td.batch_size[0])
        seed_sim.load_state(state)
        policy_td = self._seed(td.clone())
        if "baseline" in policy_td.keys():  # a baseline's progress (the Tour's stop) follows the real episode
            td.set("baseline", policy_td.get("baseline").clone())
        actions = [policy_td.get(self.action_key)]
        for _ in range(1, self.settings.horizon):
            out = seed_sim._step(TensorDict({self.action_key: actions[-1]}, batch_size=seed_sim.batch_size))
            policy_td = policy_td.clone()
            policy_td.set(self.observation_key, out.get(self.observation_key))
            policy_td.set("pending_bits", out["pending_bits"])
            policy_td = self._seed(policy_td)
            actions.append(policy_td.get(self.action_key))
        self.slots_simulated += td.batch_size[0] * self.settings.horizon
        return torch.stack(actions, dim=1).clamp(-1.0, 1.0)  # (E, H, *action_shape)

    # ------------------------------------------------------------------ one decision
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        start = time.perf_counter()
        s, episodes = self.settings, td.batch_size[0]
        sim, _ = self._envs(episodes)
        state = self.env.save_state()
        if bool((state.rows["slot"] == 0).all()):
            self._plan = None  # a new episode: no plan to warm-start from
        future = self._future(state)
        planning = state.with_rng(future)
        progress = td.get("baseline", None)  # the seed's progress before this slot (None at the first)
        progress = progress.clone() if progress is not None else None
        seeded = self._seed is not None
        if seeded:
            first_plan = self._seed_plan(td, planning)  # also moves the seed's progress along the real episode
            if self._plan is None:
                self._plan, self._plan_length = first_plan, 0
        if self._plan is None:
            self._plan = torch.zeros(episodes, s.horizon, *self.action_shape, device=self.device)
            self._plan_length = s.horizon
        mean = self._plan
        lengths = torch.full((episodes, s.samples), s.horizon, device=self.device)
        lengths[:, 0] = self._plan_length  # the shifted best plan, its last slot the seed's: its exact continuation
        if seeded and s.samples > 1:
            lengths[:, 1] = 0  # the seed policy itself
        best_value = torch.full((episodes,), -float("inf"), device=self.device)
        best = mean.clone()
        for iteration in range(s.iterations):
            actions = (mean.unsqueeze(1) + self._smooth_noise(episodes)).clamp(-1.0, 1.0)
            actions[:, 0] = self._plan if iteration == 0 else mean
            values, taken = self._returns(sim, planning, actions, lengths, progress)
            if iteration == 0:
                lengths[:, 0] = s.horizon  # later iterations perturb the mean: candidates of their own
            top_value, top = values.max(dim=1)
            improved = top_value > best_value
            best_value = torch.where(improved, top_value, best_value)
            best = torch.where(self._broadcast(improved[:, None]), taken[torch.arange(episodes), top], best)
            if s.method == "cem":
                elite = self._broadcast(values.topk(s.elites, dim=1).indices[:, :, None])
                mean = taken.gather(1, elite.expand(-1, -1, s.horizon, *self.action_shape)).mean(dim=1)
            else:
                spread = values.std(dim=1, keepdim=True).clamp_min(1e-6)
                weights = torch.softmax((values - values.max(dim=1, keepdim=True).values) / (s.temperature * spread), 1)
                mean = (self._broadcast(weights[:, :, None]) * taken).sum(dim=1)
        # Execute the best sequence's first action; keep the rest, shifted, as the next plan.
        self._plan = torch.cat([best[:, 1:], best[:, -1:]], dim=1)
        self._plan_length = s.horizon - 1 if seeded else s.horizon
        self.decisions += 1
        self.seconds += time.perf_counter() - start
        td.set(self.action_key, best[:, 0])
        return td
