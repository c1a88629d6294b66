"""Data-parallel training over 2 (forced) CPU devices equals training on one device.

Runs in a subprocess because ``--xla_force_host_platform_device_count`` must be set before JAX starts.
"""

import json
import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import json
    import jax
    import numpy as np
    from vidbot_jax import coarse
    from vidbot_jax.train import batches, sharding, synthetic_coarse
    from vidbot_jax.train.coarse_step import CoarseTask, TrainConfig, make_init_state, make_train_step
    from vidbot_jax.train.optim import OptimConfig

    assert len(jax.devices()) == 2, jax.devices()
    # A minimal contact model: the test is about sharding, not capacity (few ops -> fast compiles).
    contact = coarse.ContactConfig(crop_size=16, channels=(4, 8), norm_groups=4, token_dim=8, num_latents=2,
                                   num_heads=1, num_self_attn_layers=1, transformer_layers=0, dropout=0.0)
    task = CoarseTask("contact", contact=contact)
    # No warm-up: both steps update the parameters.
    cfg = TrainConfig(batch_size=4, optim=OptimConfig(learning_rate=1e-3, warmup_steps=0, total_steps=10))
    syn = synthetic_coarse.SyntheticConfig(height=16, width=28, points_per_label=8)
    ds, _ = synthetic_coarse.make_samples(4, 0, syn, text_encoder=synthetic_coarse.random_text_encoder())
    out = {}
    # Initialise once (on one device) and copy the same state to the 2-device mesh (one init compile).
    init = jax.device_get(make_init_state(task, cfg.optim, sharding.data_mesh(jax.devices()[:1]))(
        jax.random.PRNGKey(0)))
    for name, devices in (("one", jax.devices()[:1]), ("two", jax.devices())):
        mesh = sharding.data_mesh(devices)
        state = sharding.replicate(init, mesh)
        step = make_train_step(task, cfg.optim, cfg.ema_decay, mesh)
        metrics = []
        for i in range(2):
            b = sharding.shard_batch(ds.batch(batches.batch_indices(0, 4, 4, i)), mesh)
            if name == "two":
                assert len(b.obs.rgb.addressable_shards) == 2 and b.obs.rgb.addressable_shards[0].data.shape[0] == 2
            state, m = step(state, b)
            metrics.append({k: float(v) for k, v in m.items()})
        if name == "two":
            assert state.params["token_proj"]["kernel"].sharding.is_fully_replicated
        out[name] = (jax.device_get(state.params), metrics)
    diff = np.concatenate([np.abs(a - b).ravel() for a, b in zip(jax.tree_util.tree_leaves(out["one"][0]),
                                                                 jax.tree_util.tree_leaves(out["two"][0]))])
    print(json.dumps({"param_diff_max": float(diff.max()), "param_diff_p99": float(np.quantile(diff, 0.99)),
                      "metrics_one": out["one"][1], "metrics_two": out["two"][1]}))
""")


def test_two_device_data_parallel_step_matches_one_device():
    # Less LLVM optimisation: compiles about twice as fast, which is what this test spends its time on.
    flags = "--xla_force_host_platform_device_count=2 --xla_backend_optimization_level=0"
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=flags)
    res = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-4000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    print(out)
    # Same global batch, same loss and gradient up to float summation order (the gradient is reduced across
    # devices in another order). Adam divides by sqrt(v): a parameter whose gradient is ~0 can move by up to
    # ~lr either way on such noise, so parameters are compared loosely and the bulk of them tightly.
    for a, b in zip(out["metrics_one"], out["metrics_two"], strict=True):
        for k in a:
            assert abs(a[k] - b[k]) <= 1e-4 * max(1.0, abs(a[k])), (k, a[k], b[k])
    assert out["param_diff_p99"] < 1e-6
    assert out["param_diff_max"] < 2e-3


_TWO_PROCESS_SCRIPT = """
import sys
import numpy as np
import jax
import jax.numpy as jnp
from vidbot_jax.train.sharding import initialize_distributed, data_mesh, shard_batch, replicated
initialize_distributed(sys.argv[1], 2, int(sys.argv[2]))
mesh = data_mesh()
x = np.arange(8, dtype=np.float32).reshape(4, 2)
b = shard_batch({"x": x}, mesh)
s = jax.jit(lambda t: jnp.sum(t["x"] * jnp.arange(4.0)[:, None]), out_shardings=replicated(mesh))(b)
print("RESULT", jax.process_index(), jax.device_count(), float(s))
"""


def test_two_processes_share_one_global_batch(tmp_path):
    """jax.distributed with 2 CPU processes: each feeds its rows of the same global batch; a jitted reduction over
    the batch sees all rows in order (62 = sum_i i * row_i)."""
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    script = tmp_path / "two.py"
    script.write_text(_TWO_PROCESS_SCRIPT)
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS="")
    procs = [subprocess.Popen([sys.executable, str(script), f"localhost:{port}", str(i)], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, env=env) for i in range(2)]
    outs = [p.communicate(timeout=120)[0] for p in procs]
    for i, out in enumerate(outs):
        line = [ln for ln in out.splitlines() if ln.startswith("RESULT")]
        assert line and line[0].split()[1:] == [str(i), "2", "62.0"], out[-2000:]


def test_partial_multihost_flags_are_rejected():
    from vidbot_jax.train.sharding import initialize_distributed

    assert initialize_distributed(None, None, None) is False
    with pytest.raises(ValueError, match="together"):
        initialize_distributed("localhost:1234", 2, None)
    with pytest.raises(ValueError, match="process_id"):
        initialize_distributed("localhost:1234", 2, 2)
    with pytest.raises(ValueError, match="HOST:PORT"):
        initialize_distributed("localhost", 2, 0)
