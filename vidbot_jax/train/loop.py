"""The training loop shared by ``vidbot train goal|contact|fine``: resumable, logged, checkpointed.

Writes under ``out_dir``: ``checkpoints/<step>/`` (Orbax, the full TrainState: resumable), ``log.jsonl`` (one
JSON line of metrics per ``log_every`` steps), ``losses.png`` and ``params_ema/`` (the EMA parameters only:
what ships). Re-running the same command resumes from the latest checkpoint (same step, optimiser state, EMA,
data position and PRNG stream), so an interrupted run ends with the parameters an uninterrupted one would have had.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Protocol

import jax
import numpy as np
from tqdm.auto import tqdm

from vidbot_jax.train import batches, checkpoint, sharding
from vidbot_jax.train.coarse_step import TrainConfig, abstract_state, metrics_to_host, setup
from vidbot_jax.train.warm_start import warm_start


class Samples(Protocol):
    """What the loop trains on: ``len(ds)`` samples and ``ds.batch(indices)`` -> a host batch pytree."""

    def __len__(self) -> int: ...

    def batch(self, indices: np.ndarray) -> Any: ...


def jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x):
        return jsonable(dataclasses.asdict(x))
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    return x


def train_config(*, steps: int, batch_size: int, seed: int, learning_rate: float, warmup_steps: int,
                 log_every: int, checkpoint_every: int) -> TrainConfig:
    """The loop settings of a CLI run (the schedule spans ``steps``)."""
    from vidbot_jax.train.optim import OptimConfig

    return TrainConfig(batch_size=batch_size, steps=steps, seed=seed, log_every=log_every,
                       checkpoint_every=checkpoint_every,
                       optim=OptimConfig(learning_rate=learning_rate, warmup_steps=warmup_steps, total_steps=steps))


def plot_losses(log: list[dict], path: Path) -> None:
    """PNG of every logged loss term against the step (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    steps = [r["step"] for r in log]
    for k in sorted({k for r in log for k in r} - {"step", "time_s", "grad_norm", "steps_per_s"}):
        vals = np.asarray([r.get(k, np.nan) for r in log], float)
        if np.all(vals[np.isfinite(vals)] > 0):
            ax.plot(steps, vals, label=k)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def fit(task, ds: Samples, cfg: TrainConfig, out: Path, config: dict[str, Any], *, resume: bool = True,
        stop_after: int | None = None, time_budget_s: float | None = None, progress: bool = True,
        init_params: Any = None) -> dict[str, Any]:
    """Trains ``task`` (``init_params`` / ``loss`` protocol) on ``ds`` for ``cfg.steps`` steps.

    ``config`` (JSON) must hold ``task`` and ``train`` entries: a resumed run checks them against the checkpoint's.
    ``stop_after`` / ``time_budget_s``: stop early with a checkpoint (a re-run resumes); the schedule still spans
    ``cfg.steps``. ``init_params``: start a fresh run from these parameters (a warm start, e.g. a shipped
    release's) instead of ``task.init_params``; they must have the task's shapes. A resumed run ignores them (its
    checkpoint already descends from them). Returns a summary with the final state under ``"state"``.
    """
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(config, indent=1))
    mesh, state, step_fn = setup(task, cfg)
    ckpt = checkpoint.Checkpointer(out / "checkpoints")
    log_path = out / "log.jsonl"
    if resume and ckpt.latest_step() is not None:
        state, meta = ckpt.restore(abstract_state(task, cfg.optim, mesh))
        if meta.get("task") != config["task"] or meta.get("train") != config["train"]:
            raise ValueError(f"the checkpoint in {ckpt.directory} was made with another configuration; "
                             "use another out_dir or resume=False")
        start = int(state.step)
        if log_path.exists():  # drop log lines past the checkpoint: the resumed run writes them again
            kept = [ln for ln in log_path.read_text().splitlines() if ln and json.loads(ln)["step"] <= start]
            log_path.write_text("".join(k + "\n" for k in kept))
    else:
        if log_path.exists():
            log_path.unlink()
        if init_params is not None:
            state = warm_start(state, init_params, cfg, mesh)
    meta = {"task": config["task"], "train": config["train"]}

    position = int(state.data_position)
    start = int(state.step)
    end = cfg.steps if stop_after is None else min(cfg.steps, stop_after)
    t0 = time.perf_counter()
    t_last, n_last = t0, start
    stopped_by_budget = False
    bar = tqdm(total=end, initial=start, desc=f"train {getattr(task, 'kind', 'model')}", unit="step",
               disable=not progress, mininterval=2.0)
    for i in range(start, end):
        idx = batches.batch_indices(cfg.seed, len(ds), cfg.batch_size, position)
        position += 1
        state, metrics = step_fn(state, sharding.shard_batch(ds.batch(idx), mesh))
        done = i + 1
        bar.update(1)
        over = time_budget_s is not None and time.perf_counter() - t0 > time_budget_s
        if done % cfg.log_every == 0 or done == end or over:
            m = metrics_to_host(metrics)
            now = time.perf_counter()
            m.update(step=done, time_s=now - t0, steps_per_s=(done - n_last) / max(now - t_last, 1e-9))
            t_last, n_last = now, done
            bar.set_postfix(loss=f"{m.get('loss', float('nan')):.4g}")
            with log_path.open("a") as f:
                f.write(json.dumps(m) + "\n")
        if over:
            stopped_by_budget = True
            break
        if done % cfg.checkpoint_every == 0 and done != end:
            ckpt.save(state, meta)
    bar.close()
    ckpt.save(state, meta)
    ckpt.close()
    checkpoint.save_params(out / "params_ema", jax.device_get(state.ema_params))
    log = [json.loads(ln) for ln in log_path.read_text().splitlines() if ln] if log_path.exists() else []
    if log:
        plot_losses(log, out / "losses.png")
    return {
        "state": state,
        "steps_done": int(state.step),
        "stopped_by_time_budget": stopped_by_budget,
        "final": log[-1] if log else None,
        "params_ema_bytes": checkpoint.directory_size_bytes(out / "params_ema"),
        "out_dir": str(out),
        "wall_s": time.perf_counter() - t0,
    }
