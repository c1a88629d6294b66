"""vidbot_jax/determinism.py: the deterministic-GPU-ops flag, its switch, and what a run records of it."""

import os
import subprocess
import sys
import warnings

import jax.numpy as jnp
import pytest

from vidbot_jax import determinism

FLAG = determinism.DETERMINISTIC_GPU_FLAG


def test_flag_parsing_reads_the_last_mention():
    assert determinism.flag_value({}) is None
    assert determinism.flag_value({"XLA_FLAGS": "--xla_gpu_deterministic_ops"}) == "true"
    env = {"XLA_FLAGS": f"--xla_foo=1 {FLAG} --xla_gpu_deterministic_ops=false"}
    assert determinism.flag_value(env) == "false" and not determinism.deterministic_gpu_ops_on(env)
    assert determinism.deterministic_gpu_ops_on({"XLA_FLAGS": f"--xla_foo=1 {FLAG}"})


@pytest.mark.parametrize("env", [{"VIDBOT_DETERMINISTIC": "0"}, {"VIDBOT_DETERMINISTIC": "off", "XLA_FLAGS": "-x"},
                                 {"XLA_FLAGS": "--xla_gpu_deterministic_ops=false"}])
def test_opted_out_or_already_set_leaves_xla_flags_alone(env):
    before = dict(env)
    assert determinism.use_deterministic_gpu_ops(env) is False
    assert env == before


def test_after_the_backends_started_it_changes_nothing():
    jnp.ones(2).block_until_ready()  # starts the (CPU) backend
    env = {"XLA_FLAGS": "--xla_foo=1"}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # CPU only: nothing to warn about
        assert determinism.use_deterministic_gpu_ops(env) is False
    assert env == {"XLA_FLAGS": "--xla_foo=1"}
    assert determinism.xla_flags_config(env) == {"xla_flags": "--xla_foo=1", "deterministic_gpu_ops": False}


def test_a_fresh_process_gets_the_flag_and_still_computes():
    code = ("import os; from vidbot_jax import determinism as d; on = d.use_deterministic_gpu_ops(); "
            "import jax.numpy as jnp; s = float(jnp.arange(4.0).sum()); "
            "print(on, s, d.xla_flags_config()['deterministic_gpu_ops'], os.environ['XLA_FLAGS'])")
    other = "--xla_cpu_enable_fast_math=false"  # a real flag: XLA aborts on unknown ones
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "VIDBOT_DETERMINISTIC")}
    out = subprocess.run([sys.executable, "-c", code], env={**env, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": other},
                         capture_output=True, text=True, check=True, timeout=120).stdout.split()
    assert out[:3] == ["True", "6.0", "True"]
    assert " ".join(out[3:]) == f"{other} {FLAG}"
