"""Benchmark of the MJX benchmark environments (issue 3, item 9). Prints JSON (and writes it with --out).

Measures, per task:
  * ``exec``: the full affordance executor (``envs.executor.execute_mjx``: jit(vmap(scan(mjx.step))) plus grasp,
    slip and collision bookkeeping) on oracle rollouts, env steps/s = batch x control steps / wall time;
  * ``raw``: bare ``jit(vmap(scan(mjx.step)))`` on the same model and controller targets (no bookkeeping);
  * ``cpu``: plain MuJoCo ``mujoco.rollout`` with all CPU cores (``--cpu-threads``) on the same model, the same
    controller targets and the grasp switched on at the same step (control_spec = CTRL | EQ_ACTIVE);
and the wall time of the whole paper protocol (13 tasks x 3 views x 5 oracle trajectories, ``envs.evaluate``,
MJX backend, both templates compiled concurrently) in fresh subprocesses with a cold and then a warm persistent
compilation cache (``jax.config.update("jax_compilation_cache_dir", ...)``).

GPU (defaults there: batches 64,1024,8192, all 13 tasks, bare-step rollouts for T05/T06, protocol cold + warm;
about 12 compilations in all). To stay inside a 10-minute call, split it:
    python experiments/bench_envs.py --no-protocol --out results/bench_envs/gpu_throughput.json
    python experiments/bench_envs.py --tasks none --out results/bench_envs/gpu_protocol.json
Results are written to --out after every task, so a call cut short keeps what finished.
CPU (smoke): batches 8,16 (a 2-core CPU hung at batch >= 256 in jit(vmap(scan(mjx.step))), DESIGN §10):
    python experiments/bench_envs.py --tasks T06,T11 --no-protocol
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

T_START = time.time()
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _protocol_child(args) -> None:
    import jax

    if args.cache_dir:
        jax.config.update("jax_compilation_cache_dir", args.cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    from envs.evaluate import evaluate

    t_import = time.time() - T_START
    render = args.render == "yes"
    if args.render == "auto":
        try:
            from envs.cameras import observe
            from envs.instance import build_task

            observe(build_task("T01", 0), 0)
            render = True
        except Exception:  # noqa: BLE001 - no GL on this machine: camera parameters only
            render = False
    t0 = time.time()
    m = evaluate("oracle", tasks="all", trials=5, views="0,1,2", seed=args.seed, backend="mjx", out_dir=None,
                 video=False, render=render)
    wall = time.time() - t0
    print(json.dumps({"protocol_wall_s": wall, "process_wall_s": time.time() - T_START, "import_s": t_import,
                      "render": render, "mean_success": m["mean_success"], "timing_s": m["timing_s"],
                      "n_trials": len(m["trials"])}))


def _oracle_inputs(inst, B):
    import numpy as np

    from envs.executor import Affordance
    from envs.policies import oracle_affordance

    cam = inst.views[0]
    a = oracle_affordance(inst, cam.cam_from_world)
    rep = lambda x: np.repeat(np.asarray(x), B, axis=0)  # noqa: E731
    return Affordance(rep(a.contact), rep(a.approach), rep(a.trajectory)), np.repeat(cam.cam_from_world[None], B, 0)


def _time(fn, repeats):
    import jax

    t0 = time.time()
    jax.block_until_ready(fn())
    first = time.time() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.time()
        jax.block_until_ready(fn())
        ts.append(time.time() - t0)
    ts.sort()
    return first, ts[len(ts) // 2]


def _raw_roll(m, d, targets):
    """Bare physics: lax.scan of mjx.step over the controller targets (model and targets are arguments, so all
    tasks of a template share one compiled program)."""
    import jax

    from envs.executor import mjx  # imported quietly there (its missing-Warp notice goes to stderr)

    return jax.lax.scan(lambda d, u: (mjx.step(m, d.replace(ctrl=u)), None), d, targets)[0].qpos


def _make_raw():
    import jax

    return jax.jit(jax.vmap(_raw_roll, in_axes=(None, 0, None)))


_RAW = None


def bench_task(task, batches, cfg, repeats, cpu_threads, cpu_batch, do_raw, do_cpu):
    global _RAW
    if _RAW is None:
        _RAW = _make_raw()
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    from envs import prims as P
    from envs.executor import execute_mjx, grasp_quat, make_template_batch, mjx, plan_targets, put_model, to_world
    from envs.instance import build_task

    inst = build_task(task, 0)
    batch = make_template_batch([inst])
    H = 80
    T = cfg.n_steps(H)
    out = {"task": task, "template": inst.template, "control_steps": T, "exec": {}, "raw": {}, "cpu": None}
    aff1, cams1 = _oracle_inputs(inst, 1)
    c, a, tau = to_world(aff1.contact[0].astype(np.float64), aff1.approach[0].astype(np.float64),
                         aff1.trajectory[0].astype(np.float64), cams1[0].astype(np.float64), xp=np)
    targets, p0 = plan_targets(c, a, tau, cfg, xp=np)
    for B in batches:
        aff, cams = _oracle_inputs(inst, B)
        idx = np.zeros(B, np.int32)
        fn = lambda aff=aff, cams=cams, idx=idx: execute_mjx(batch, idx, aff, cams, cfg)  # noqa: E731
        first, t = _time(fn, repeats)
        r = fn().to_numpy()
        out["exec"][str(B)] = {"steps_per_s": B * T / t, "rollout_s": t, "first_call_s": first,
                               "success_rate": float(r.success.mean())}
        if do_raw:
            m = put_model(inst.mj_model)
            m = m.replace(body_quat=m.body_quat.at[inst.grip_body].set(jnp.asarray(grasp_quat(a), jnp.float32)))
            d0 = mjx.make_data(m)
            q = np.asarray(inst.qpos_init, np.float32).copy()
            q[inst.grip_qadr:inst.grip_qadr + 3] = p0
            d0 = d0.replace(qpos=jnp.asarray(q), ctrl=jnp.asarray(p0, jnp.float32))
            tg = jnp.asarray(targets, jnp.float32)
            db = jax.tree_util.tree_map(lambda x, B=B: jnp.broadcast_to(x, (B,) + x.shape), d0)
            first, t = _time(lambda m=m, db=db, tg=tg: _RAW(m, db, tg), repeats)
            out["raw"][str(B)] = {"steps_per_s": B * T / t, "rollout_s": t, "first_call_s": first}
    if do_cpu:
        import copy

        from mujoco import rollout

        m = copy.deepcopy(inst.mj_model)
        m.body_quat[inst.grip_body] = grasp_quat(a)
        ta = inst.arrays
        ge, pb = int(ta.grasp_eq), int(ta.part_body)
        d = mujoco.MjData(m)
        d.qpos[:] = inst.qpos_init
        d.qpos[inst.grip_qadr:inst.grip_qadr + 3] = c  # anchor from the grasp pose at the contact
        mujoco.mj_kinematics(m, d)
        local = d.xmat[pb].reshape(3, 3).T @ (c - d.xpos[pb])
        if inst.attach == "weld":
            qg = d.xquat[inst.grip_body].copy()
            qg[1:] *= -1
            rel = np.zeros(4)
            mujoco.mju_mulQuat(rel, qg, d.xquat[pb])
            m.eq_data[ge, :11] = np.concatenate([local, np.zeros(3), rel, [1.0]])
        else:
            m.eq_data[ge, :6] = np.concatenate([np.zeros(3), local])
        d.qpos[inst.grip_qadr:inst.grip_qadr + 3] = p0
        d.ctrl[:] = p0
        mujoco.mj_forward(m, d)
        full = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
        x0 = np.zeros(mujoco.mj_stateSize(m, full))
        mujoco.mj_getState(m, d, x0, full)
        spec = int(mujoco.mjtState.mjSTATE_CTRL) | int(mujoco.mjtState.mjSTATE_EQ_ACTIVE)
        u = np.zeros((T, mujoco.mj_stateSize(m, spec)))
        scratch = mujoco.MjData(m)
        for k in range(T):
            scratch.ctrl[:] = targets[k]
            scratch.eq_active[:] = 0
            scratch.eq_active[ge] = 1 if k >= cfg.attach_step else 0
            mujoco.mj_getState(m, scratch, u[k], spec)
        Bc = cpu_batch
        x0b = np.repeat(x0[None], Bc, 0)
        ub = np.repeat(u[None], Bc, 0)
        datas = [mujoco.MjData(m) for _ in range(cpu_threads)]
        with rollout.Rollout(nthread=cpu_threads) as ro:
            ro.rollout(m, datas, x0b[:cpu_threads], ub[:cpu_threads], control_spec=spec)  # warm-up
            ts = []
            for _ in range(max(1, repeats)):
                t0 = time.time()
                state, _ = ro.rollout(m, datas, x0b, ub, control_spec=spec)
                ts.append(time.time() - t0)
        ts.sort()
        t = ts[len(ts) // 2]
        qadr = 1 + int(ta.dof_qadr)  # FULLPHYSICS state: time, then qpos
        dof = state[:, -1, qadr] - float(ta.dof_offset)
        ok = (dof >= float(ta.success_lo)) & (dof <= float(ta.success_hi))
        out["cpu"] = {"steps_per_s": Bc * T / t, "batch": Bc, "threads": cpu_threads, "rollout_s": t,
                      "dof_predicate_rate": float(ok.mean())}
    del P
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default="all")
    ap.add_argument("--batches", default=None, help="comma list; default 64,1024,8192 on GPU, 8,16 on CPU")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--cpu-threads", type=int, default=os.cpu_count())
    ap.add_argument("--cpu-batch", type=int, default=None,
                    help="rollouts for mujoco.rollout (default: min(max batch, 2048))")
    ap.add_argument("--raw-tasks", default="T05,T06", help="tasks that also get the bare mjx.step rollout ('all')")
    ap.add_argument("--no-raw", action="store_true")
    ap.add_argument("--no-cpu", action="store_true")
    ap.add_argument("--no-protocol", action="store_true")
    ap.add_argument("--render", choices=("auto", "yes", "no"), default="auto",
                    help="render the protocol's observations (needs EGL/OSMesa)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    ap.add_argument("--log-compiles", action="store_true", help="jax_log_compiles (catch recompilation)")
    ap.add_argument("--protocol-child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--cache-dir", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    if args.protocol_child:
        _protocol_child(args)
        return
    import jax
    import mujoco

    if args.log_compiles:
        jax.config.update("jax_log_compiles", True)
    from envs.executor import ExecConfig
    from envs.tasks import parse_tasks

    gpu = jax.default_backend() == "gpu"
    batches = [int(b) for b in (args.batches or ("64,1024,8192" if gpu else "8,16")).split(",")]
    cpu_batch = args.cpu_batch or min(max(batches), 2048)
    raw_tasks = {t.task_id for t in parse_tasks(args.raw_tasks)} if args.raw_tasks else set()
    cfg = ExecConfig()
    res = {"device": str(jax.devices()[0]), "backend": jax.default_backend(), "jax": jax.__version__,
           "mujoco": mujoco.__version__, "cpu_count": os.cpu_count(), "batches": batches,
           "date": time.strftime("%Y-%m-%d %H:%M:%S"), "tasks": [], "protocol": None}

    def dump():
        if args.out:
            os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
            with open(args.out, "w") as f:
                json.dump(res, f, indent=1)

    specs = [] if args.tasks.strip().lower() in ("", "none") else parse_tasks(args.tasks)
    for spec in specs:
        r = bench_task(spec.task_id, batches, cfg, args.repeats, args.cpu_threads, cpu_batch,
                       not args.no_raw and spec.task_id in raw_tasks, not args.no_cpu)
        res["tasks"].append(r)
        dump()
        print(json.dumps({"task": r["task"], "exec": {b: round(v["steps_per_s"]) for b, v in r["exec"].items()},
                          "cpu": round(r["cpu"]["steps_per_s"]) if r["cpu"] else None}), file=sys.stderr,
              flush=True)
    if not args.no_protocol:
        cache = tempfile.mkdtemp(prefix="vidbot_jax_cache_")
        prot = {"cache_dir": cache}
        for phase in ("cold", "warm"):
            t0 = time.time()
            p = subprocess.run([sys.executable, os.path.abspath(__file__), "--protocol-child", "--cache-dir", cache,
                                "--render", args.render, "--seed", str(args.seed)], capture_output=True, text=True)
            line = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
            prot[phase] = json.loads(line[-1]) if line else {"error": p.stderr[-2000:]}
            prot[phase]["subprocess_wall_s"] = time.time() - t0
            res["protocol"] = prot
            dump()
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
