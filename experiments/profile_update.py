"""Where one SAC update spends its time, eager and compiled: the diagnostic behind docs/performance.md.

Builds our SAC as ``experiments/bench_train.py`` does (256×256, batch 256, uniform replay, one
torch thread, the real factories), fills the buffer with a random-policy rollout, and times, in
interleaved rounds (median of ``--rounds``):

1. the parts of an eager update: ``buffer.sample()``, the loss forward, forward + backward, the
   three Adam steps, the soft target update, and the whole update, also with TorchRL's ``vmap``
   over the twin Qs replaced by a loop (``deactivate_vmap``) and with Adam's per-tensor loop
   instead of our fused Adam;
2. the loss forward + backward under ``torch.compile`` with inductor's CPU vector width
   (``cpp.simdlen``, bits) left to inductor, at 512 (AVX-512), 256 (AVX2) and 1 (scalar
   kernels, our ``compile.cpu_simdlen`` default), against eager;
3. one compiled kernel that writes a bool tensor (a ReLU's mask, saved for the backward) per
   vector width, against eager: the reason the vectorised kernels lose on this CPU;
4. the whole update at the training defaults (128×128): SAC and SAC-PP, eager and compiled,
   against a plain-PyTorch SAC update of the same shapes and batch, eager and compiled (no
   TensorDict, no TorchRL, fused Adam: the least Python a SAC update needs, a floor for any
   library on this CPU);
5. (``--profile``) a ``torch.profiler`` table of the top operators of 30 eager updates.

Usage (from the repository root)::

    python -m experiments.profile_update --out experiments/results/profile_update.json
    python -m experiments.profile_update --profile
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

from uavbls.training.benchmarking import agent_with_filled_buffer, cpu_model, interleaved_ms, write_json


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--per-round", type=int, default=30, help="calls per round and variant")
    parser.add_argument("--profile", action="store_true", help="also print a torch.profiler operator table")
    parser.add_argument("--out", type=Path, default=None, help="JSON result file")
    return parser.parse_args()


BENCH_TRAIN_SAC = [
    "algo=sac",
    "replay=uniform",
    "model.actor=mlp",
    "model.actor_hidden=[256,256]",
    "model.critic_hidden=[256,256]",
    "algo.batch_size=256",
]


def build_agent(extra: list[str]):
    overrides = ["threads=1", *extra]
    torch.set_num_threads(1)
    _, _, agent = agent_with_filled_buffer(overrides, n_envs=8, steps=160)
    return agent, overrides


def plain_torch_sac_update(
    obs_dim: int, action_dim: int, hidden: int, batch: int, compiled: bool = False
) -> Callable[[], None]:
    """One SAC update written directly in PyTorch, CleanRL-style: the floor for the table of §3.

    The arithmetic of ``SACLoss``'s update at the same shapes: a tanh-Gaussian actor, twin Qs
    with target copies, the clipped double-Q target with the entropy term, the actor loss through
    the critics' detached weights, the temperature loss, one backward, three fused Adam steps and a
    soft target update. Networks are bare weight tensors, so ``compiled=True`` puts the whole loss
    (forward and, through AOTAutograd, backward) under ``torch.compile`` with no module machinery.
    """

    def mlp(n_in: int, n_out: int) -> list[torch.Tensor]:
        params = []
        for fan_in, fan_out in ((n_in, hidden), (hidden, hidden), (hidden, n_out)):
            layer = torch.nn.Linear(fan_in, fan_out)
            params += [layer.weight.detach().requires_grad_(), layer.bias.detach().requires_grad_()]
        return params

    def forward(params: list[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        x = torch.relu(torch.nn.functional.linear(x, params[0], params[1]))
        x = torch.relu(torch.nn.functional.linear(x, params[2], params[3]))
        return torch.nn.functional.linear(x, params[4], params[5])

    actor, q1, q2 = mlp(obs_dim, 2 * action_dim), mlp(obs_dim + action_dim, 1), mlp(obs_dim + action_dim, 1)
    q1_target, q2_target = [p.detach().clone() for p in q1], [p.detach().clone() for p in q2]
    log_alpha = torch.zeros(1, requires_grad=True)
    optimizers = [
        torch.optim.Adam(actor, lr=3e-4, fused=True),
        torch.optim.Adam([*q1, *q2], lr=3e-4, fused=True),
        torch.optim.Adam([log_alpha], lr=3e-4, fused=True),
    ]
    obs, next_obs = torch.randn(batch, obs_dim), torch.randn(batch, obs_dim)
    action = torch.rand(batch, action_dim) * 2 - 1
    reward, done = torch.randn(batch, 1), torch.zeros(batch, 1)

    def policy(o: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, log_scale = forward(actor, o).chunk(2, dim=-1)
        scale = log_scale.clamp(-5.0, 2.0).exp()
        noise = torch.randn_like(loc)
        pre_tanh = loc + scale * noise
        log_prob = -0.5 * noise.pow(2) - scale.log() - 0.5 * math.log(2 * math.pi)
        log_prob = log_prob - 2.0 * (math.log(2.0) - pre_tanh - torch.nn.functional.softplus(-2.0 * pre_tanh))
        return torch.tanh(pre_tanh), log_prob.sum(-1, keepdim=True)

    def total_loss() -> torch.Tensor:
        alpha = log_alpha.exp().detach()
        with torch.no_grad():
            next_action, next_log_prob = policy(next_obs)
            next_input = torch.cat([next_obs, next_action], dim=-1)
            next_q = torch.min(forward(q1_target, next_input), forward(q2_target, next_input))
            target = reward + 0.99 * (1.0 - done) * (next_q - alpha * next_log_prob)
        data_input = torch.cat([obs, action], dim=-1)
        loss_q = (forward(q1, data_input) - target).pow(2).mean() + (forward(q2, data_input) - target).pow(2).mean()
        new_action, log_prob = policy(obs)
        new_input = torch.cat([obs, new_action], dim=-1)
        # The actor's loss goes through the critics' detached weights: it must not move them.
        q_new = torch.min(forward([p.detach() for p in q1], new_input), forward([p.detach() for p in q2], new_input))
        loss_actor = (alpha * log_prob - q_new).mean()
        loss_alpha = -(log_alpha * (log_prob.detach() - action_dim)).mean()
        return loss_q + loss_actor + loss_alpha

    loss_fn = torch.compile(total_loss) if compiled else total_loss
    q_params, target_params = [*q1, *q2], [*q1_target, *q2_target]

    def run() -> None:
        for optimizer in optimizers:
            optimizer.zero_grad(set_to_none=True)
        loss_fn().backward()
        for optimizer in optimizers:
            optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(target_params, q_params, 0.005)

    run.state = {"actor": actor, "critics": q_params, "targets": target_params, "log_alpha": [log_alpha]}  # type: ignore[attr-defined]
    return run


def main() -> None:
    args = parse_args()
    agent, overrides = build_agent(BENCH_TRAIN_SAC)
    # The same update with TorchRL's vmap over the twin Qs replaced by a loop, and with Adam's
    # per-tensor loop instead of the fused kernel.
    no_vmap, _ = build_agent(BENCH_TRAIN_SAC)
    no_vmap.loss_module.deactivate_vmap = True
    no_vmap.loss_module._make_vmap()
    per_tensor, _ = build_agent(BENCH_TRAIN_SAC)  # our Adam is fused; this is torch's per-tensor loop
    for optimizer in per_tensor.optimizers.values():
        for group in optimizer.param_groups:
            group.update(fused=False, foreach=False)
    loss = agent.loss_module
    optimizers = list(agent.optimizers.values())
    sample = agent.buffer.sample()

    def total_loss(td):
        losses = loss(td)
        return losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]

    def forward_backward(fn: Callable) -> Callable[[], None]:
        def run() -> None:
            for optimizer in optimizers:
                optimizer.zero_grad(set_to_none=True)
            fn(sample.clone()).backward()

        return run

    def step_all() -> None:
        for optimizer in optimizers:
            optimizer.step()

    def forward_only() -> None:
        total_loss(sample.clone())

    times = interleaved_ms(
        {
            "buffer.sample()": agent.buffer.sample,
            "loss forward": forward_only,
            "loss forward + backward": forward_backward(total_loss),
            "3 Adam steps": step_all,
            "soft target update": agent.target_updater.step,
            "whole update": agent.gradient_step,
            "whole update, vmap off": no_vmap.gradient_step,
            "whole update, per-tensor Adam": per_tensor.gradient_step,
        },
        args.rounds,
        args.per_round,
        warmup=3,
    )
    parts = {name: statistics.median(ms) for name, ms in times.items()}
    print("eager update, 256×256, batch 256, 1 thread (median ms per call)")
    for name, ms in parts.items():
        print(f"  {name:28s} {ms:7.2f} ms")

    # One compiled copy of the loss per inductor CPU vector width (cpp.simdlen, in bits; 1 = scalar
    # kernels, None = inductor's choice). They must be distinct functions: dynamo caches compiled
    # graphs on the code object, so one function would reuse one graph.
    def loss_default(td):
        return total_loss(td)

    def loss_512(td):
        return total_loss(td)

    def loss_256(td):
        return total_loss(td)

    def loss_scalar(td):
        return total_loss(td)

    compiled = {}
    for label, simdlen, fn in (
        ("inductor's choice", None, loss_default),
        ("512 (AVX-512)", 512, loss_512),
        ("256 (AVX2)", 256, loss_256),
        ("1 (scalar)", 1, loss_scalar),
    ):
        compiled_fn = torch.compile(fn, options={"cpp.simdlen": simdlen})
        start = time.perf_counter()
        forward_backward(compiled_fn)()
        compiled[label] = (compiled_fn, time.perf_counter() - start)
    times = interleaved_ms(
        {
            "eager": forward_backward(total_loss),
            **{f"compiled, simdlen {label}": forward_backward(fn) for label, (fn, _) in compiled.items()},
        },
        args.rounds,
        args.per_round,
        warmup=3,
    )
    versus = {name: statistics.median(ms) for name, ms in times.items()}
    print("loss forward + backward (median ms per call)")
    for name, ms in versus.items():
        print(f"  {name:32s} {ms:7.2f} ms")
    print("  compile time: " + ", ".join(f"{label} {seconds:.1f} s" for label, (_, seconds) in compiled.items()))

    # Why vectorised kernels lose here: a kernel that writes a bool tensor (each ReLU's mask, saved
    # for the backward), alone, at one ReLU's size (batch × 128), per vector width.
    x = torch.randn(256, 128)
    mask_variants: dict[str, Callable[[], object]] = {"eager `x <= 0`": lambda: x <= 0}
    for label, simdlen in (("inductor's choice", None), ("512 (AVX-512)", 512), ("256 (AVX2)", 256), ("1 (scalar)", 1)):
        # Each torch.compile wrapper compiles its own kernel: dynamo guards its cache on the backend.
        fn = torch.compile(lambda t: t <= 0, options={"cpp.simdlen": simdlen})
        mask_variants[f"compiled, simdlen {label}"] = lambda fn=fn: fn(x)
    times = interleaved_ms(mask_variants, args.rounds, 200, warmup=3)
    mask_us = {name: 1e3 * statistics.median(ms) for name, ms in times.items()}
    print("writing a 256×128 bool mask (median µs per call)")
    for name, us in mask_us.items():
        print(f"  {name:32s} {us:7.1f} µs")

    # The defaults of `python -m uavbls.train` (128×128, batch 256): SAC and SAC-PP, eager and compiled.
    defaults: dict[str, Callable[[], None]] = {}
    for name, extra in (("sac", ["algo=sac"]), ("sac_pp", ["algo=sac_pp"])):
        for mode, compile_flag in (("eager", []), ("compiled", ["compile.enabled=true"])):
            defaults[f"{name} {mode}"] = build_agent([*extra, *compile_flag])[0].gradient_step
    reference = build_agent(["algo=sac"])[0]
    obs_dim = reference.buffer.sample()["observation"].shape[-1]
    action_dim = reference.action_spec.shape[-1]
    hidden = reference.config.model.critic_hidden[0]
    for compiled_floor in (False, True):  # compiled with the settings our compiled agents just set
        label = f"plain PyTorch SAC ({hidden}×{hidden}), {'compiled' if compiled_floor else 'eager'}"
        defaults[label] = plain_torch_sac_update(obs_dim, action_dim, hidden, reference.algo.batch_size, compiled_floor)
    times = interleaved_ms(defaults, args.rounds, args.per_round // 2, warmup=3)
    default_sizes = {name: statistics.median(ms) for name, ms in times.items()}
    print("whole update at the training defaults, 128×128, batch 256 (median ms per update)")
    for name, ms in default_sizes.items():
        print(f"  {name:32s} {ms:7.2f} ms")

    table = None
    if args.profile:
        from torch.profiler import profile

        with profile() as prof:
            for _ in range(30):
                agent.gradient_step()
        table = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=20)
        print(table)

    if args.out is not None:
        record = {
            "benchmark": "profile_update",
            "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
            "machine": {"cpu_model": cpu_model(), "torch": torch.__version__, "loadavg": os.getloadavg()},
            "overrides": overrides,
            "eager_parts_ms": parts,
            "forward_backward_ms": versus,
            "compile_s": {str(k): v[1] for k, v in compiled.items()},
            "bool_mask_store_us": mask_us,
            "default_sizes_update_ms": default_sizes,
            "profile_table": table,
        }
        write_json(args.out, record)


if __name__ == "__main__":
    main()
