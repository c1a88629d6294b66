"""vidbot_jax/compile_options.py: the sampler's XLA options, their switch, and that a jit accepts them."""

import jax
import jax.numpy as jnp
import pytest

from vidbot_jax import compile_options


def test_default_is_concurrent_graphs_and_none_turns_them_off(monkeypatch):
    monkeypatch.delenv("VIDBOT_XLA_OPTIONS", raising=False)
    assert compile_options.sampler_options() == dict(compile_options.CONCURRENT_GRAPHS)
    assert compile_options.sampler_options()["xla_gpu_command_buffer_scheduling_mode"] == "CONCURRENT"
    monkeypatch.setenv("VIDBOT_XLA_OPTIONS", "none")
    assert compile_options.sampler_options() == {}
    monkeypatch.setenv("VIDBOT_XLA_OPTIONS", "fast")
    with pytest.raises(ValueError, match="VIDBOT_XLA_OPTIONS"):
        compile_options.sampler_options()


def test_a_jit_with_the_options_compiles_and_computes_the_same():
    f = lambda x: jnp.cumsum(jnp.sin(x) * 2.0)  # noqa: E731
    x = jnp.linspace(0.0, 1.0, 7)
    got = jax.jit(f, compiler_options=compile_options.sampler_options())(x)
    assert jnp.array_equal(got, jax.jit(f)(x))
