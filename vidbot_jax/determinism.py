"""Bit-for-bit repeatable GPU runs: XLA's deterministic GPU ops, turned on by the evaluation entry points.

Without them a GPU run repeats exactly only where its compiled programs are reused (the same machine with its
compilation cache). XLA's autotuner picks among kernels that round differently by timing them on the card, so
another card of the same kind, or the same one with a cold cache, computes other floats, and the MJX contacts
amplify them: Table 1's paper protocol on two H200s moved 38 of its 195 trials, with no final DoF equal
(experiments/README.md, forty-fifth session). With ``--xla_gpu_deterministic_ops=true`` the same 75 trials on
two H200s, each with a cold cache, gave the same final DoF to the last bit, and took no longer.

The flag is process-wide (``$XLA_FLAGS``), read once when JAX starts its backends (at the first array
operation), so ``use_deterministic_gpu_ops`` must run before that; the CPU ignores it. ``$VIDBOT_DETERMINISTIC=0``
leaves ``$XLA_FLAGS`` alone (e.g. to time the autotuned kernels). Training and the speed benchmarks do not call
it.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import MutableMapping

DETERMINISTIC_GPU_FLAG = "--xla_gpu_deterministic_ops=true"
FLAG_NAME = DETERMINISTIC_GPU_FLAG.split("=")[0]
OFF_VALUES = ("0", "off", "false", "no")


def flag_value(environ: MutableMapping[str, str] | None = None) -> str | None:
    """The value ``$XLA_FLAGS`` gives the deterministic-ops flag (its last mention; "true" when bare), or None."""
    env = os.environ if environ is None else environ
    value = None
    for f in env.get("XLA_FLAGS", "").split():
        name, _, v = f.partition("=")
        if name == FLAG_NAME:
            value = v or "true"
    return value


def deterministic_gpu_ops_on(environ: MutableMapping[str, str] | None = None) -> bool:
    """Whether ``$XLA_FLAGS`` asks for XLA's deterministic GPU ops."""
    return (flag_value(environ) or "false").lower() in ("true", "1")


def use_deterministic_gpu_ops(environ: MutableMapping[str, str] | None = None) -> bool:
    """Adds ``DETERMINISTIC_GPU_FLAG`` to ``$XLA_FLAGS`` (unless ``$VIDBOT_DETERMINISTIC`` is 0/off/false/no, or
    ``$XLA_FLAGS`` sets the flag either way already); -> whether this process's GPU programs are deterministic.

    If JAX's backends have started already the flag can no longer apply: it returns False, with a RuntimeWarning
    where a GPU is in use.
    """
    env = os.environ if environ is None else environ
    if env.get("VIDBOT_DETERMINISTIC", "1").strip().lower() in OFF_VALUES or flag_value(env) is not None:
        return deterministic_gpu_ops_on(env)
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        import jax

        if all(d.platform == "cpu" for d in jax.devices()):
            return False  # no GPU programs to make deterministic
        warnings.warn("JAX's backends have started, so XLA's deterministic GPU ops cannot be turned on in this "
                      f"process; set XLA_FLAGS={DETERMINISTIC_GPU_FLAG} before running it for repeatable GPU runs",
                      RuntimeWarning, stacklevel=2)
        return False
    env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {DETERMINISTIC_GPU_FLAG}".strip()
    return True


def xla_flags_config(environ: MutableMapping[str, str] | None = None) -> dict:
    """What a run records of its XLA flags (``config.json``)."""
    env = os.environ if environ is None else environ
    return {"xla_flags": env.get("XLA_FLAGS", ""), "deterministic_gpu_ops": deterministic_gpu_ops_on(env)}
