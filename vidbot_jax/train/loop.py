"""The training loop shared by ``vidbot train goal|contact|fine``: resumable, logged, checkpointed.

Writes under ``out_dir``: ``checkpoints/<step>/`` (Orbax, the full TrainState: resumable), ``log.jsonl`` (one
JSON line of metrics per ``log_every`` steps), ``losses.png`` and ``params_ema/`` (the last EMA parameters
only). Re-running the same command resumes from the latest checkpoint (same step, optimiser state, EMA,
data position and PRNG stream), so an interrupted run ends with the parameters an uninterrupted one would have had.

With held-out samples (``fit(..., val=, val_every=)``; the CLIs' ``--val-fraction``, split by
:func:`holdout_split`), the EMA parameters are scored by the task's deterministic loss (``task.loss(params,
batch, None)``: fixed noise levels and draws) at step 0 (the starting parameters: what a fine-tuning must beat)
and every ``val_every`` steps; the scores go into ``log.jsonl`` as ``val_<metric>``, and ``params_best/`` holds
the EMA parameters of the lowest validation loss (``params_best.json``: its step and scores), which is what
loads and ships by default (:func:`run_params_dir`). A model that memorises its clips shows it there: the
sixth session's fine model had 0.9 cm x0 error on its own training clips and 6.9 cm on new ones
(``experiments/fine_inputs.py``).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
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


class Subset:
    """Samples ``indices`` of ``ds`` (a training or held-out split), with ``ds``'s ``batch`` protocol."""

    def __init__(self, ds: Samples, indices: np.ndarray) -> None:
        self.ds, self.indices = ds, np.asarray(indices, np.int64)

    def __len__(self) -> int:
        return int(self.indices.shape[0])

    def batch(self, indices: np.ndarray) -> Any:
        return self.ds.batch(self.indices[np.asarray(indices, np.int64)])


def holdout_split(n: int, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """(training, held-out) indices of ``n`` samples: every m-th sample is held out, m = round(1 / fraction).

    Deterministic and stable as a dataset grows (a resumed build only appends), and interleaved with the build
    order, so every task family is in both parts. ``fraction`` 0: nothing held out."""
    if not 0.0 <= fraction <= 0.5:
        raise ValueError(f"validation fraction must be in [0, 0.5]; got {fraction}")
    idx = np.arange(int(n))
    if fraction == 0.0:
        return idx, idx[:0]
    m = max(2, round(1.0 / fraction))
    held = idx % m == m - 1
    if not held.any():
        raise ValueError(f"validation fraction {fraction} holds out no sample of {n} (every {m}th is held out); "
                         "use a larger fraction or more data")
    return idx[~held], idx[held]


def split_samples(ds: Samples, fraction: float) -> tuple[Samples, Samples | None, dict[str, Any]]:
    """-> (training samples, held-out samples or None, the split's JSON record)."""
    train, held = holdout_split(len(ds), fraction)
    record = {"fraction": float(fraction), "held_out": int(held.shape[0]), "train": int(train.shape[0])}
    if held.shape[0] == 0:
        return ds, None, record
    return Subset(ds, train), Subset(ds, held), record


PARAMS_SELECT = ("best", "last")


def run_params_dir(run: str | Path, select: str = "best") -> Path:
    """The parameter folder of a finished run: ``select="best"`` -> ``params_best/`` (the lowest validation
    loss) where the run held samples out, else ``params_ema/`` (the last EMA); ``"last"`` -> ``params_ema/``."""
    if select not in PARAMS_SELECT:
        raise ValueError(f"select must be one of {PARAMS_SELECT}; got {select!r}")
    run = Path(run)
    if select == "best" and (run / "params_best").is_dir():
        return run / "params_best"
    if not (run / "params_ema").is_dir():
        raise FileNotFoundError(f"{run}: no params_ema/ (not a finished training run)")
    return run / "params_ema"


def validate(eval_fn, params: Any, val: Samples, batch_size: int, mesh) -> dict[str, float]:
    """Means of ``eval_fn(params, batch)``'s metrics over the held-out samples, as ``val_<metric>``.

    Chunks of ``batch_size`` (one compilation, the training batch's sharding); the last chunk is filled from the
    start of the held-out set, so every sample counts at least once."""
    n = len(val)
    chunks = -(-n // batch_size)
    order = np.resize(np.arange(n), chunks * batch_size)
    sums: dict[str, float] = {}
    for c in range(chunks):
        m = metrics_to_host(eval_fn(params, sharding.shard_batch(val.batch(order[c * batch_size:(c + 1) *
                                                                                 batch_size]), mesh)))
        for k, v in m.items():
            sums[k] = sums.get(k, 0.0) + float(v)
    return {f"val_{k}": v / chunks for k, v in sums.items()}


def _eval_metrics(task, params: Any, batch: Any) -> dict[str, Any]:
    loss, aux = task.loss(params, batch, None)
    return {"loss": loss, **aux}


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
    for k in sorted({k for r in log for k in r} - {"step", "time_s", "grad_norm", "steps_per_s"}):
        rows = [r for r in log if k in r]  # validation scores are logged at their own steps
        steps = [r["step"] for r in rows]
        vals = np.asarray([r[k] for r in rows], float)
        if np.all(vals[np.isfinite(vals)] > 0):
            ax.plot(steps, vals, label=k, ls="--" if k.startswith("val_") else "-", marker="." if len(rows) < 30
                    else None)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def fit(task, ds: Samples, cfg: TrainConfig, out: Path, config: dict[str, Any], *, resume: bool = True,
        stop_after: int | None = None, time_budget_s: float | None = None, progress: bool = True,
        init_params: Any = None, val: Samples | None = None, val_every: int = 0) -> dict[str, Any]:
    """Trains ``task`` (``init_params`` / ``loss`` protocol) on ``ds`` for ``cfg.steps`` steps.

    ``config`` (JSON) must hold ``task`` and ``train`` entries: a resumed run checks them against the checkpoint's.
    ``stop_after`` / ``time_budget_s``: stop early with a checkpoint (a re-run resumes); the schedule still spans
    ``cfg.steps``. ``init_params``: start a fresh run from these parameters (a warm start, e.g. a shipped
    release's) instead of ``task.init_params``; they must have the task's shapes. A resumed run ignores them (its
    checkpoint already descends from them). ``val`` / ``val_every``: held-out samples scored every ``val_every``
    steps, at the schedule's last step and at a time-budget stop (module docstring); ``config["validation"]``
    (the split's record) is checked on resume like ``task`` and ``train``. Returns a summary with the final
    state under ``"state"``.
    """
    if val is not None and len(val) == 0:
        val = None
    if val is not None and val_every < 1:
        raise ValueError(f"val_every must be >= 1 with held-out samples; got {val_every}")
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(config, indent=1))
    mesh, state, step_fn = setup(task, cfg)
    ckpt = checkpoint.Checkpointer(out / "checkpoints")
    log_path = out / "log.jsonl"
    if resume and ckpt.latest_step() is not None:
        state, meta = ckpt.restore(abstract_state(task, cfg.optim, mesh))
        if (meta.get("task") != config["task"] or meta.get("train") != config["train"]
                or meta.get("validation") != config.get("validation")):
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
    if config.get("validation") is not None:
        meta["validation"] = config["validation"]

    position = int(state.data_position)
    start = int(state.step)
    best_path, best = out / "params_best.json", None
    if start > 0 and val is not None and best_path.exists():
        best = json.loads(best_path.read_text())
        # Scored after the checkpoint: this run scores that step again, and its score is the lowest up to there.
        if best["step"] > start:
            best = None
    elif start == 0:  # a fresh run: no selection of an earlier run's
        best_path.unlink(missing_ok=True)
        shutil.rmtree(out / "params_best", ignore_errors=True)
    if val is not None:
        eval_fn = jax.jit(lambda p, b: _eval_metrics(task, p, b))

        def keep_if_best(step: int, scores: dict[str, float], params) -> None:
            nonlocal best
            if best is None or scores["val_loss"] < best["val_loss"]:
                best = {"step": step, **scores}
                checkpoint.save_params(out / "params_best", jax.device_get(params))
                best_path.write_text(json.dumps(best))

        if start == 0:  # the starting parameters' score (a warm start's: what fine-tuning must beat)
            scores = validate(eval_fn, state.ema_params, val, cfg.batch_size, mesh)
            keep_if_best(0, scores, state.ema_params)
            with log_path.open("a") as f:
                f.write(json.dumps({**scores, "step": 0, "time_s": 0.0}) + "\n")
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
        # not at a stop_after stop (a simulated kill): a resumed run then scores what an uninterrupted one does
        scored = val is not None and (done % val_every == 0 or done == cfg.steps or over)
        logged = done % cfg.log_every == 0 or done == end or over
        if logged or scored:
            m = metrics_to_host(metrics) if logged else {}
            if scored:
                scores = validate(eval_fn, state.ema_params, val, cfg.batch_size, mesh)
                keep_if_best(done, scores, state.ema_params)
                m.update(scores)
            now = time.perf_counter()
            m.update(step=done, time_s=now - t0, steps_per_s=(done - n_last) / max(now - t_last, 1e-9))
            t_last, n_last = now, done
            bar.set_postfix(loss=f"{m.get('loss', m.get('val_loss', float('nan'))):.4g}")
            with log_path.open("a") as f:
                f.write(json.dumps(m) + "\n")
        if over:
            stopped_by_budget = True
            break
        if done % cfg.checkpoint_every == 0 and done != end:
            ckpt.save(state, meta)
    bar.close()
    if ckpt.latest_step() != int(state.step):  # a re-run of a finished run steps nowhere and has its checkpoint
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
        "validation": None if val is None else {**config.get("validation", {}), "best": best},
        "out_dir": str(out),
        "wall_s": time.perf_counter() - t0,
    }
