"""A benchmark sweep split over 4 (forced) CPU devices gives the rollouts of the one-device sweep.

Runs in a subprocess because ``--xla_force_host_platform_device_count`` must be set before JAX starts.
"""

import json
import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import json
    import jax
    from envs.protocol import collect_protocol, run_chunked
    from vidbot_jax.train.sharding import data_mesh

    assert len(jax.devices()) == 4, jax.devices()
    # Oracle affordances on the drawer: 2 views x 3 trials = 6 rollouts, padded to 8 over the 4 devices.
    trials = collect_protocol("oracle", "paper", "T06", seed=0, render=False, trials=3, views="0,1")
    one = run_chunked(trials, "mjx")
    four = run_chunked(trials, "mjx", mesh=data_mesh())
    print(json.dumps({"one": one, "four": four}))
""")


def test_sharded_sweep_equals_the_unsharded_one():
    # keeps the session's compile flags (conftest) and adds the forced device count
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4".strip()
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=900,
                       cwd=root)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert len(out["one"]) == len(out["four"]) == 6
    for a, b in zip(out["one"], out["four"], strict=True):
        assert {k: v for k, v in a.items() if isinstance(v, bool)} == {k: v for k, v in b.items()
                                                                       if isinstance(v, bool)}
        for k in ("dof_final", "dof_max", "max_force"):
            assert abs(a[k] - b[k]) <= 1e-4 * (1.0 + abs(a[k])), (k, a[k], b[k])
    assert sum(t["success"] for t in out["one"]) >= 5  # the oracle opens the drawer: the rollouts did run
