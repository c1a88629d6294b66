"""XLA compiler options of the package's jitted inference entry points.

They are passed per compilation (``jax.jit(..., compiler_options=...)``), so they apply to these functions only
and need no process-wide ``XLA_FLAGS``. Options of another backend are ignored by the one compiling (the CPU
ignores the GPU's).

``SAMPLER``: the guided sampler's denoising loop body runs on the GPU as one CUDA graph of about 350 small
kernels per step (BENCHMARKS.md, fourth and seventh measurements). Scheduled concurrently, independent kernels
of the U-Net's forward and backward passes (the residual branch, the two GroupNorm reductions) overlap: on two
H100s one observation took 3-5 % less (97.9-102.0 ms against 101.2-103.7 ms serialised). The setting changes
only the schedule, not what is computed. ``$VIDBOT_XLA_OPTIONS=none`` turns them off, for comparisons.
"""

from __future__ import annotations

import os
from types import MappingProxyType

CONCURRENT_GRAPHS = MappingProxyType({
    "xla_gpu_command_buffer_scheduling_mode": "CONCURRENT",
    "xla_gpu_graph_enable_concurrent_region": True,
})


def sampler_options() -> dict:
    """The compiler options of ``affordance.predict``'s jit (a fresh dict; empty if ``$VIDBOT_XLA_OPTIONS=none``)."""
    choice = os.environ.get("VIDBOT_XLA_OPTIONS", "default")
    if choice not in ("default", "none"):
        raise ValueError(f"$VIDBOT_XLA_OPTIONS must be 'default' or 'none'; got {choice!r}")
    return {} if choice == "none" else dict(CONCURRENT_GRAPHS)


SAMPLER = sampler_options()
