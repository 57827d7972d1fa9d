"""Benchmark FAVOR+ vs exact softmax attention (forward + backward) over sequence length.

Each (kernel, sequence length) runs in a fresh subprocess so that peak-memory readings do not
leak between configurations. Timing: median wall time of several forward+backward steps after
warm-up. Memory:

* CUDA: ``torch.cuda.max_memory_allocated`` during the timed steps minus the allocation before
  them (tensor memory only, caching-allocator reserve excluded).
* CPU: peak resident set size during the steps minus RSS before them, from ``/proc/self/status``
  (VmHWM after resetting it by writing "5" to ``/proc/self/clear_refs``). This is process-level
  and coarse (allocator caching, thread stacks, a few MiB of noise), so the analytic size of the
  largest attention intermediate is reported next to it.

Usage::

    python -m experiments.bench_attention --quick
    python -m experiments.bench_attention --device cuda --batch 4
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SEQ_LENS = (8, 32, 128, 512, 2048, 8192)
MIB = 2**20


# --------------------------------------------------------------------------- worker side


def _proc_status_kib(field: str) -> int | None:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak_rss() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0); False where not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _analytic_bytes(kernel: str, batch: int, heads: int, seq: int, head_dim: int, m: int) -> dict[str, int]:
    """Largest attention-specific intermediate (float32), as a scale reference."""
    if kernel == "favor":
        # phi(Q) and phi(K): (B, H, S, m) each; phi(K)^T V is only (B, H, m, hd).
        return {"favor_features_BHSm": batch * heads * seq * m * 4}
    # The math SDPA path materialises the (B, H, S, S) score/probability matrix; fused
    # (flash / memory-efficient) paths do not.
    return {"softmax_scores_BHSS_if_materialised": batch * heads * seq * seq * 4}


def run_worker(cfg: dict[str, Any]) -> dict[str, Any]:
    import torch

    from uavbls.models.performer import MultiHeadAttention
    from uavbls.training.benchmarking import interleaved_ms

    torch.set_num_threads(cfg["threads"])
    torch.manual_seed(0)
    device = torch.device(cfg["device"])
    cuda = device.type == "cuda"
    mha = MultiHeadAttention(cfg["d_model"], cfg["heads"], kernel=cfg["kernel"], n_features=cfg["features"]).to(device)
    x = torch.randn(cfg["batch"], cfg["seq"], cfg["d_model"], device=device, requires_grad=True)

    def step() -> None:
        mha.zero_grad(set_to_none=True)
        x.grad = None
        mha(x).sum().backward()

    def sync() -> None:
        if cuda:
            torch.cuda.synchronize(device)

    for _ in range(cfg["warmup"]):
        step()
    sync()

    hwm_reset, base_rss = False, None
    if cuda:
        torch.cuda.reset_peak_memory_stats(device)
        base_alloc = torch.cuda.memory_allocated(device)
    else:
        hwm_reset = _reset_peak_rss()
        base_rss = _proc_status_kib("VmRSS")

    times_ms = interleaved_ms({"step": step}, cfg["repeats"], 1, warmup=0, device=device)["step"]
    out: dict[str, Any] = {
        "median_ms": statistics.median(times_ms),
        "min_ms": min(times_ms),
        "times_ms": times_ms,
    }
    if cuda:
        out["peak_mem_bytes"] = torch.cuda.max_memory_allocated(device) - base_alloc
        out["mem_method"] = "cuda max_memory_allocated minus allocated before timed steps"
    else:
        hwm = _proc_status_kib("VmHWM")
        if hwm is not None and base_rss is not None:
            out["peak_mem_bytes"] = max(0, hwm - base_rss) * 1024
        else:
            out["peak_mem_bytes"] = None
        out["mem_method"] = (
            "/proc VmHWM minus VmRSS before timed steps (HWM reset via clear_refs)"
            if hwm_reset
            else "/proc VmHWM minus VmRSS before timed steps (HWM NOT reset: includes earlier peaks, unreliable)"
        )
    out.update(
        _analytic_bytes(
            cfg["kernel"], cfg["batch"], cfg["heads"], cfg["seq"], cfg["d_model"] // cfg["heads"], cfg["features"]
        )
    )
    return out


def probe_sdpa_backend(device: str) -> list[str]:
    """Names of the SDPA ops actually dispatched for a small softmax step (via the profiler)."""
    import torch
    from torch.profiler import ProfilerActivity, profile

    from uavbls.models.performer import MultiHeadAttention

    mha = MultiHeadAttention(64, 4, kernel="softmax").to(device)
    x = torch.randn(1, 64, 64, device=device, requires_grad=True)
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device == "cuda" else [])
    with profile(activities=activities) as prof:
        mha(x).sum().backward()
    names = {e.key for e in prof.key_averages()}
    return sorted(n for n in names if "attention" in n.lower() or "flash" in n.lower() or "efficient" in n.lower())


# --------------------------------------------------------------------------- driver side


def _run_config(cfg: dict[str, Any], timeout: float) -> dict[str, Any]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--_worker", json.dumps(cfg)]
    env = dict(os.environ, OMP_NUM_THREADS=str(cfg["threads"]), MKL_NUM_THREADS=str(cfg["threads"]))
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, check=False)
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {timeout:.0f} s"}
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        return {"error": f"exit {proc.returncode}: " + " | ".join(tail)}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _fmt_mib(value: int | None) -> str:
    return "n/a" if value is None else f"{value / MIB:.1f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer repeats (1 warm-up, 3 timed)")
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "experiments/results/bench_attention.json")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--d-model", type=int, default=64)
    parser.add_argument("--heads", type=int, default=4)
    parser.add_argument("--features", type=int, default=64)
    parser.add_argument("--seq-lens", type=int, nargs="+", default=list(DEFAULT_SEQ_LENS))
    parser.add_argument("--warmup", type=int, default=None, help="default 3 (1 with --quick)")
    parser.add_argument("--repeats", type=int, default=None, help="default 10 (3 with --quick)")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds per configuration")
    parser.add_argument("--_worker", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args._worker is not None:
        cfg = json.loads(args._worker)
        print(json.dumps({"ops": probe_sdpa_backend(cfg["device"])} if cfg.get("probe") else run_worker(cfg)))
        return 0

    import torch

    if args.device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    elif args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda requested but CUDA is not available")
    else:
        device = args.device
    warmup = args.warmup if args.warmup is not None else (1 if args.quick else 3)
    repeats = args.repeats if args.repeats is not None else (3 if args.quick else 10)
    torch.set_num_threads(args.threads)

    base = {
        "device": device,
        "threads": args.threads,
        "batch": args.batch,
        "d_model": args.d_model,
        "heads": args.heads,
        "features": args.features,
        "warmup": warmup,
        "repeats": repeats,
    }
    rows = []
    t_start = time.perf_counter()
    for seq in args.seq_lens:
        row: dict[str, Any] = {"seq": seq}
        for kernel in ("favor", "softmax"):
            row[kernel] = _run_config({**base, "kernel": kernel, "seq": seq}, args.timeout)
        rows.append(row)
        f, s = row["favor"], row["softmax"]
        print(
            f"  seq={seq:>6}  favor={f.get('median_ms', float('nan')):9.2f} ms  "
            f"softmax={s.get('median_ms', float('nan')):9.2f} ms  {f.get('error', '')}{s.get('error', '')}",
            flush=True,
        )

    # Crossover: shortest length from which favor is faster at every longer measured length.
    crossover = None
    for row in reversed(rows):
        f, s = row["favor"].get("median_ms"), row["softmax"].get("median_ms")
        if f is None or s is None or f >= s:
            break
        crossover = row["seq"]

    header = (
        f"{'seq':>6} | {'favor ms':>9} | {'softmax ms':>10} | {'soft/favor':>10} | "
        f"{'favor MiB':>9} | {'softmax MiB':>11} | {'BHSm MiB':>8} | {'BHSS MiB':>8}"
    )
    print()
    print(
        f"device={device} threads={args.threads} batch={args.batch} d_model={args.d_model} heads={args.heads} "
        f"features={args.features} (median of {repeats} after {warmup} warm-up; memory = peak increase)"
    )
    print(header)
    print("-" * len(header))
    for row in rows:
        f, s = row["favor"], row["softmax"]
        fm, sm = f.get("median_ms"), s.get("median_ms")
        ratio = f"{sm / fm:10.2f}" if fm and sm else f"{'n/a':>10}"
        print(
            f"{row['seq']:>6} | {fm if fm is not None else float('nan'):9.2f} | "
            f"{sm if sm is not None else float('nan'):10.2f} | {ratio} | "
            f"{_fmt_mib(f.get('peak_mem_bytes')):>9} | {_fmt_mib(s.get('peak_mem_bytes')):>11} | "
            f"{_fmt_mib(f.get('favor_features_BHSm')):>8} | "
            f"{_fmt_mib(s.get('softmax_scores_BHSS_if_materialised')):>8}"
        )
    print(f"crossover (favor faster from here on): {crossover if crossover is not None else 'none in range'}")

    # In a subprocess too: keeps the profiler's start-up chatter out of this output.
    probe = _run_config({"probe": True, "device": device, "threads": args.threads}, args.timeout)
    backend_ops = probe.get("ops", [f"probe failed: {probe.get('error')}"])
    print(f"softmax SDPA ops dispatched: {backend_ops}")

    mem_method = next(
        (r[k]["mem_method"] for r in rows for k in ("favor", "softmax") if "mem_method" in r[k]),
        None,
    )
    result = {
        "benchmark": "MultiHeadAttention forward+backward (loss = output.sum())",
        "config": {**base, "seq_lens": args.seq_lens, "quick": args.quick},
        "environment": {
            "torch": torch.__version__,
            "python": platform.python_version(),
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "cuda_device": torch.cuda.get_device_name() if device == "cuda" else None,
        },
        "memory_measurement": {
            "method": mem_method,
            "notes": (
                "Each configuration runs in a fresh subprocess. peak_mem_bytes is the peak increase over the "
                "timed steps. On CPU it is process RSS (coarse, includes allocator caching and noise of a few "
                "MiB; small configurations read as ~0). Analytic sizes are float32 bytes of the largest "
                "attention intermediate: favor_features_BHSm for FAVOR+, and the (B,H,S,S) matrix the "
                "softmax path would hold if SDPA used its math backend (fused backends do not materialise it)."
            ),
        },
        "softmax_sdpa_ops": backend_ops,
        "timing": "median wall-clock ms per forward+backward step, after warm-up",
        "crossover_seq": crossover,
        "rows": rows,
        "wall_s": time.perf_counter() - t_start,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}  ({result['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
