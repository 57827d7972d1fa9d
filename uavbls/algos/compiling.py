"""``torch.compile`` of the learners' loss computations: the one place ``compile.*`` is read.

Only losses go through it: their backward is compiled with them, while the optimiser steps and
the collector's and evaluation's policy calls stay eager (they would recompile on every change of
batch shape or grad mode and gain little).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import torch

from uavbls.config.validation import ConfigError

if TYPE_CHECKING:
    from uavbls.config.schema import CompileConfig

# Modes whose compiled code runs under CUDA graphs on a GPU.
CUDA_GRAPH_MODES = ("reduce-overhead", "max-autotune")


def cpp_compiler() -> str | None:
    """The C++ compiler inductor would use on CPU: $CXX, else the first of g++, c++, clang++ on PATH."""
    candidates = [os.environ["CXX"]] if os.environ.get("CXX") else ["g++", "c++", "clang++"]
    return next((path for path in map(shutil.which, candidates) if path), None)


def compile_loss(fn: Callable[..., Any], settings: CompileConfig, device: torch.device) -> Callable[..., Any]:
    """``fn`` under ``torch.compile`` when ``settings.enabled``, else ``fn`` itself."""
    if not settings.enabled:
        return fn
    if device.type == "cpu" and not cpp_compiler():
        raise ConfigError(
            "compile.enabled=true is invalid here: on CPU torch.compile's inductor needs a C++ compiler, "
            "and none was found (CXX, g++, c++, clang++); install one or set compile.enabled=false"
        )
    import torch._inductor.config as inductor_config

    # Process-wide settings, read when a call compiles (the backward's at its first backward):
    # set from this config each time, so the agent built last decides.
    inductor_config.fallback_random = settings.fallback_random
    if device.type == "cpu":
        inductor_config.cpp.simdlen = settings.cpu_simdlen
    mode = str(getattr(settings.mode, "value", settings.mode))
    compiled = torch.compile(fn, mode=mode)
    if device.type != "cuda" or mode not in CUDA_GRAPH_MODES:
        return compiled

    def new_step(*args: Any, **kwargs: Any) -> Any:
        # CUDA graphs replay into the memory of their previous outputs: each call starts a new
        # step, whose outputs may overwrite the last update's (already consumed) ones.
        torch.compiler.cudagraph_mark_step_begin()
        return compiled(*args, **kwargs)

    return new_step
