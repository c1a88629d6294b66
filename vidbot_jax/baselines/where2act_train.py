"""``vidbot train where2act``: the Where2Act baseline learned from simulated interaction, and its release.

Data (Where2Act's self-supervised exploration): for each articulated task and training scene seed
``WHERE2ACT_SEED_OFFSET + i`` (object instances never used by the evaluation, the demonstrations or GAPartNet),
seeded random views; on each view ``pixels_per_view`` pixels of the part mask, each with ``directions_per_pixel``
random 3D directions and lengths. Every (pixel, direction, length) is a straight poke executed in MJX: the gripper
approaches the back-projected pixel along the inward normal (PCA of the depth neighbourhood), grasps, and follows
``contact + s * L * d``; all pokes of a scene run in vmapped ``execute_mjx`` calls of ``chunk`` rollouts (one
compiled program for every scene of the articulated template). A poke is a success of a primitive when the grasp
attached, nothing collided and the DoF moved the primitive's way (0 opening: away from the closed state, 1
closing) by at least ``success_fraction`` of the task's travel ``|goal - q0|``.

Exploration prior: Where2Act explores uniformly; a straight pull succeeds only within ~10 degrees of a drawer's
axis, so uniform directions on a few thousand pokes would give almost no positives. Directions are therefore drawn
from a mixture (documented in :class:`ExploreConfig`): around +-normal (pulls / pushes), in the tangent plane
(sliding doors, hinge tangents) and uniformly on the sphere.

The release (``where2act.safetensors`` + ``where2act.json``) stores the line length per primitive: the median,
over the successful pokes of the task's own primitive, of the length that reaches the task goal at the poke's rate
(``L * travel / progress``).
"""

from __future__ import annotations

import dataclasses
import time
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from vidbot_jax import coarse, geometry
from vidbot_jax.baselines import release, where2act
from vidbot_jax.baselines.samples import ArraySamples

RELEASE_NAME = "where2act"
WHERE2ACT_SEED_OFFSET = 3_000_000  # training scenes (evaluation: small seeds; demos: 1e6+; GAPartNet: 2e6+)


@dataclasses.dataclass(frozen=True)
class ExploreConfig:
    """The simulated interaction (metres, degrees)."""

    views_per_scene: int = 2
    pixels_per_view: int = 16  # part-mask pixels poked per view
    directions_per_pixel: int = 4  # pokes per pixel (the actionability label: any of them succeeded)
    chunk: int = 64  # rollouts per execute_mjx call (one compiled shape; keep <= 64 on a 2-core CPU)
    min_length_m: float = 0.15  # poke lengths L ~ U(min, max)
    max_length_m: float = 0.6
    success_fraction: float = 0.5  # of |goal - q0| the DoF must move the primitive's way
    normal_prob: float = 0.35  # direction mixture: within cone_deg of +-normal (sign 50/50) ...
    tangent_prob: float = 0.35  # ... in the tangent plane (tilted within cone_deg) ... else uniform on the sphere
    cone_deg: float = 20.0
    normal_window: int = 7  # pixels (half-resolution image), as our model's normal_window
    min_mask_px: int = 20  # views showing fewer part pixels are skipped


def small_explore() -> ExploreConfig:
    """16 pokes per view, one view per scene: tests and CPU smoke runs."""
    return ExploreConfig(views_per_scene=1, pixels_per_view=4, directions_per_pixel=4, chunk=16)


@dataclasses.dataclass(frozen=True)
class Where2ActTask:
    cfg: where2act.Where2ActConfig = where2act.Where2ActConfig()
    kind: str = "where2act"

    def init_params(self, key: jax.Array) -> dict:
        return where2act.init_params(self.cfg, key)

    def loss(self, params: dict, batch: dict, rng: jax.Array | None) -> tuple[jax.Array, dict]:
        return where2act.loss_fn(params, batch, self.cfg)


class PokeSamples(ArraySamples):
    """One row per view: x (N, S, S, 6), uv (N, M, 2) crop pixels, direction (N, M, D, 3), success (N, M, D, 2),
    valid (N, M, D); the line length per primitive (``travel``) and exploration statistics (``stats``)."""

    def __init__(self, arrays: dict[str, np.ndarray], travel: dict[str, float], stats: dict[str, Any]) -> None:
        super().__init__(arrays)
        self.travel = travel
        self.stats = stats


# ------------------------------------------------------------------------------------------------------------
# pokes: directions, affordances, execution, labels
# ------------------------------------------------------------------------------------------------------------


def _tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (N, 3) orthogonal to the unit normals n (N, 3) and to each other."""
    ref = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t1 = np.cross(n, ref)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    return t1, np.cross(n, t1)


def sample_directions(rng: np.random.Generator, normals: np.ndarray, count: int, cfg: ExploreConfig) -> np.ndarray:
    """(M, count, 3) unit exploration directions around the unit outward normals (M, 3), camera frame (mixture
    of :class:`ExploreConfig`)."""
    m = normals.shape[0]
    n = np.repeat(normals[:, None], count, 1).reshape(-1, 3).astype(np.float64)
    t1, t2 = _tangent_basis(n)
    k = n.shape[0]
    cone = np.deg2rad(cfg.cone_deg)
    phi = rng.uniform(0.0, 2 * np.pi, k)
    # around +-n: uniform on the spherical cap of half-angle cone
    cos_t = rng.uniform(np.cos(cone), 1.0, k)
    sin_t = np.sqrt(1.0 - cos_t ** 2)
    sign = np.where(rng.random(k) < 0.5, 1.0, -1.0)
    around = (sign * cos_t)[:, None] * n + (sin_t * np.cos(phi))[:, None] * t1 + (sin_t * np.sin(phi))[:, None] * t2
    # tangent plane, tilted by up to +-cone towards +-n
    tilt = rng.uniform(-cone, cone, k)
    tangent = (np.cos(tilt) * np.cos(phi))[:, None] * t1 + (np.cos(tilt) * np.sin(phi))[:, None] * t2 + \
        np.sin(tilt)[:, None] * n
    uni = rng.normal(size=(k, 3))
    uni /= np.linalg.norm(uni, axis=-1, keepdims=True)
    u = rng.random(k)[:, None]
    d = np.where(u < cfg.normal_prob, around, np.where(u < cfg.normal_prob + cfg.tangent_prob, tangent, uni))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d.reshape(m, count, 3).astype(np.float32)


@partial(jax.jit, static_argnames=("horizon",))
def _lines(contact, direction, length, horizon: int):
    return jax.vmap(lambda c, d, n: where2act.straight_line(c, d, n, horizon))(contact, direction, length)


def poke_affordance(contact: np.ndarray, normal: np.ndarray, direction: np.ndarray, length: np.ndarray,
                    horizon: int = 80):
    """Straight pokes -> ``envs.executor.Affordance`` (N rows, camera frame): contact (N, 3), approach = -normal
    (the outward normal (N, 3) facing the camera), trajectory = contact + s * length (N,) * direction (N, 3)."""
    from envs.executor import Affordance

    tau = _lines(jnp.asarray(contact, jnp.float32), jnp.asarray(direction, jnp.float32),
                 jnp.asarray(length, jnp.float32), horizon)
    return Affordance(contact=np.asarray(contact, np.float32), approach=-np.asarray(normal, np.float32),
                      trajectory=np.asarray(tau, np.float32))


def run_pokes(instance, aff, cam_from_world: np.ndarray, backend: str = "mjx", chunk: int = 64, batch=None):
    """Executes N pokes of one task instance (camera frame, one (4, 4) camera) -> ``RolloutResult`` (numpy, N).

    ``mjx``: vmapped ``execute_mjx`` calls of exactly ``chunk`` rollouts (the last one padded), so every scene of
    the template reuses one compiled program; ``cpu``: plain MuJoCo (``execute_cpu``), one after the other.
    """
    from envs.executor import Affordance, RolloutResult, execute_cpu, execute_mjx, make_template_batch

    n = int(np.shape(aff.contact)[0])
    T = np.asarray(cam_from_world, np.float32)
    if backend in ("cpu", "mujoco"):
        return execute_cpu(instance, aff, T)
    if backend != "mjx":
        raise ValueError(f"unknown backend {backend!r}; valid: mjx, cpu")
    batch = batch or make_template_batch([instance])
    outs = []
    for start in range(0, n, chunk):
        idx = np.arange(start, start + chunk)
        idx = np.where(idx < n, idx, start)  # pad with the chunk's first poke
        part = Affordance(*(np.asarray(getattr(aff, f))[idx] for f in ("contact", "approach", "trajectory")))
        r = execute_mjx(batch, np.zeros(chunk, np.int32), part, np.repeat(T[None], chunk, 0)).to_numpy()
        keep = min(chunk, n - start)
        outs.append(jax.tree.map(lambda a, k=keep: a[:k], r))
    fields = [f.name for f in dataclasses.fields(RolloutResult) if f.name != "qpos"]
    return RolloutResult(**{f: np.concatenate([getattr(o, f) for o in outs]) for f in fields})


def opening_sign(instance) -> float:
    """+1 / -1: the sign of the DoF change that opens the part (the task's goal direction, flipped for closing
    verbs), e.g. -1 for the microwave, whose opening is negative."""
    spec = instance.spec
    toward = float(np.sign(spec.goal - instance.q0))
    return toward if where2act.is_opening(spec.verb) else -toward


def label_pokes(result, instance, success_fraction: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """-> (success (N, 2) bool per primitive (opening, closing), opening progress (N,) in DoF units).

    A primitive succeeds when the grasp attached, nothing collided and the DoF moved its way by at least
    ``success_fraction * |goal - q0|`` of the instance's task."""
    progress = opening_sign(instance) * (np.asarray(result.dof_final, np.float64) - instance.q0)
    thr = success_fraction * abs(instance.spec.goal - instance.q0)
    ok = np.asarray(result.attached, bool) & ~np.asarray(result.collision, bool)
    return np.stack([ok & (progress >= thr), ok & (-progress >= thr)], -1), progress


# ------------------------------------------------------------------------------------------------------------
# the data set
# ------------------------------------------------------------------------------------------------------------


@partial(jax.jit, static_argnames=("cfg",))
def _inputs(obs: coarse.Observation, cfg: where2act.Where2ActConfig):
    return jax.vmap(lambda o: where2act.net_input(o, cfg))(obs)


@partial(jax.jit, static_argnames=("window",))
def _normals(depth, K, valid, uv, window: int):
    from vidbot_jax.guidance import _patch_normals

    return _patch_normals(geometry.backproject_depth(depth, K), valid, uv, window)


def _view_pokes(inst, rng: np.random.Generator, cfg: where2act.Where2ActConfig, ex: ExploreConfig):
    """Renders a random view and draws its pokes -> dict (camera, x, crop uv, contacts, normals, directions,
    lengths, valid) or None when the part is (nearly) out of view."""
    from envs.cameras import observe, random_view
    from envs.scene import SEG_PART

    cam = random_view(inst.scene, rng)
    o = observe(inst, cam)
    mask = np.asarray(o.seg) == SEG_PART
    if mask.sum() < ex.min_mask_px:
        return None
    h, w = mask.shape
    rgb, depth, K, mask = coarse.resize_observation(o.rgb, o.depth, o.K, h // 2, w // 2, mask)
    ok = mask & (depth > 0)
    if ok.sum() < ex.min_mask_px // 4:
        return None
    obs = coarse.Observation(rgb=jnp.asarray(rgb)[None], depth=jnp.asarray(depth)[None], K=jnp.asarray(K)[None],
                             mask=jnp.asarray(mask)[None], bbox=jnp.asarray(coarse.mask_bbox(mask))[None],
                             text=jnp.zeros((1, 1)))
    x, window = _inputs(obs, cfg)
    ys, xs = np.nonzero(ok)
    m, dd = ex.pixels_per_view, ex.directions_per_pixel
    pick = rng.choice(ys.size, m, replace=ys.size < m)
    uv = np.stack([xs[pick], ys[pick]], -1).astype(np.float32)
    n, good = _normals(jnp.asarray(depth), jnp.asarray(K), jnp.asarray(ok), jnp.asarray(uv), ex.normal_window)
    n, good = np.asarray(n, np.float32), np.asarray(good)
    contact = np.asarray(geometry.backproject_pixels(jnp.asarray(uv), jnp.asarray(depth[ys[pick], xs[pick]]),
                                                     jnp.asarray(K)), np.float32)
    return {"cam_from_world": o.cam_from_world, "x": np.asarray(x[0], np.float32),
            "uv": np.asarray(jax.tree.map(lambda a: a[0], window).to_crop(jnp.asarray(uv)), np.float32),
            "contact": contact, "normal": n,
            "direction": sample_directions(rng, n, dd, ex),
            "length": rng.uniform(ex.min_length_m, ex.max_length_m, (m, dd)).astype(np.float32),
            "valid": np.repeat(good[:, None], dd, 1)}


def simulate_samples(num_scenes: int, cfg: where2act.Where2ActConfig, explore: ExploreConfig = ExploreConfig(),
                     seed: int = 0, tasks=None, progress: bool = True, backend: str = "mjx") -> PokeSamples:
    """Pokes ``num_scenes`` training instances per articulated task (``explore.views_per_scene`` random views each)
    and labels them (module docstring)."""
    from envs.executor import make_template_batch
    from envs.instance import build_task
    from envs.part_labels import ARTICULATED_TASKS

    tasks = tuple(tasks or ARTICULATED_TASKS)
    bad = [t for t in tasks if t not in ARTICULATED_TASKS]
    if bad:
        raise ValueError(f"Where2Act trains on articulated tasks ({', '.join(ARTICULATED_TASKS)}); got {bad}")
    ex = explore
    dd = ex.directions_per_pixel
    rows: dict[str, list] = {k: [] for k in ("x", "uv", "direction", "success", "valid")}
    needed: dict[int, list[float]] = {0: [], 1: []}
    per_task: dict[str, dict[str, int]] = {}
    t0 = time.perf_counter()
    t_sim = 0.0
    jobs = [(t, i) for i in range(num_scenes) for t in tasks]
    bar = tqdm(jobs, desc="where2act pokes", disable=not progress)
    for tid, i in bar:
        inst = build_task(tid, WHERE2ACT_SEED_OFFSET + seed * 100_000 + i)
        rng = np.random.default_rng([int(tid[1:]), seed, i, 11])
        views = [v for v in (_view_pokes(inst, rng, cfg, ex) for _ in range(ex.views_per_scene)) if v is not None]
        if not views:
            continue
        flat = {k: np.concatenate([v[k].reshape(-1, *v[k].shape[2:]) if k in ("direction", "length", "valid")
                                   else np.repeat(v[k], dd, 0) for v in views])
                for k in ("contact", "normal", "direction", "length", "valid")}
        view_of = np.repeat(np.arange(len(views)), ex.pixels_per_view * dd)
        aff = poke_affordance(flat["contact"], flat["normal"], flat["direction"], flat["length"], cfg.horizon)
        ts = time.perf_counter()
        results = []
        batch = make_template_batch([inst]) if backend == "mjx" else None
        for j, v in enumerate(views):  # one camera per execute call
            sel = np.nonzero(view_of == j)[0]
            results.append(run_pokes(inst, aff[sel], v["cam_from_world"], backend, ex.chunk, batch))
        t_sim += time.perf_counter() - ts
        res = jax.tree.map(lambda *a: np.concatenate(a), *results)
        success, progress_ = label_pokes(res, inst, ex.success_fraction)
        success &= flat["valid"][:, None]
        p_task = 0 if where2act.is_opening(inst.spec.verb) else 1
        travel = abs(inst.spec.goal - inst.q0)
        hit = success[:, p_task]
        needed[p_task] += list(flat["length"][hit] * travel / np.abs(progress_[hit]))
        st = per_task.setdefault(tid, {"pokes": 0, "opening": 0, "closing": 0, "task_success": 0, "slip": 0,
                                       "collision": 0, "attached": 0})
        st["pokes"] += int(flat["valid"].sum())
        st["opening"] += int(success[:, 0].sum())
        st["closing"] += int(success[:, 1].sum())
        for k in ("slip", "collision", "attached"):
            st[k] += int((np.asarray(getattr(res, k)) & flat["valid"]).sum())
        st["task_success"] += int((np.asarray(res.success) & flat["valid"]).sum())
        for j, v in enumerate(views):
            sel = view_of == j
            rows["x"].append(v["x"])
            rows["uv"].append(v["uv"])
            rows["direction"].append(v["direction"])
            rows["success"].append(success[sel].reshape(ex.pixels_per_view, dd, 2))
            rows["valid"].append(v["valid"])
        bar.set_postfix(pos=f"{sum(s['opening'] + s['closing'] for s in per_task.values())}")
    if not rows["x"]:
        raise ValueError("no training view showed the task part")
    arrays = {k: np.stack(v) for k, v in rows.items()}
    arrays["success"] = arrays["success"].astype(bool)
    travel = {name: float(np.median(needed[p])) if needed[p] else float(0.5 * (ex.min_length_m + ex.max_length_m))
              for p, name in enumerate(where2act.PRIMITIVES)}
    n_pokes = int(arrays["valid"].sum())
    stats = {"views": len(rows["x"]), "pokes": n_pokes, "wall_s": time.perf_counter() - t0, "sim_s": t_sim,
             "successful_task_primitive_pokes": {where2act.PRIMITIVES[p]: len(v) for p, v in needed.items()},
             "per_task": per_task}
    return PokeSamples(arrays, travel, stats)


# ------------------------------------------------------------------------------------------------------------
# training and release
# ------------------------------------------------------------------------------------------------------------


def small_config() -> where2act.Where2ActConfig:
    """A tiny network for tests and CPU smoke runs."""
    return where2act.Where2ActConfig(crop_size=32, channels=(8, 16, 16), feature_dim=16, critic_hidden=(32,),
                                     num_proposals=16, uniform_proposals=4)


def train_where2act_main(*, out_dir: str | Path, steps: int = 2000, batch_size: int = 16, seed: int = 0,
                         learning_rate: float = 3e-4, warmup_steps: int = 100, log_every: int = 50,
                         checkpoint_every: int = 1000, small: bool = False, time_budget_s: float | None = None,
                         num_scenes: int = 24, tasks=None, explore: ExploreConfig | None = None,
                         progress: bool = True, backend: str = "mjx", **_unused) -> dict[str, Any]:
    """Simulates the pokes, trains the network, writes the run folder and ``release/``.

    ``batch_size`` counts views (each with ``pixels_per_view * directions_per_pixel`` pokes); ``small``: the tiny
    network and :func:`small_explore` (unless ``explore`` is given). Returns the loop's summary plus ``travel``
    (line length per primitive, metres) and the exploration ``data`` statistics.
    """
    cfg = small_config() if small else where2act.Where2ActConfig()
    ex = explore or (small_explore() if small else ExploreConfig())
    ds = simulate_samples(num_scenes, cfg, ex, seed, tasks, progress, backend)
    from vidbot_jax.train.loop import jsonable

    result = release.train_and_release(
        Where2ActTask(cfg), ds, out_dir, RELEASE_NAME, cfg, steps=steps, batch_size=batch_size, seed=seed,
        learning_rate=learning_rate, warmup_steps=warmup_steps, log_every=log_every,
        checkpoint_every=checkpoint_every, time_budget_s=time_budget_s, progress=progress,
        config_extra={"travel": ds.travel, "num_scenes": num_scenes, "explore": jsonable(ex), "data": ds.stats},
        release_extra={"travel": ds.travel, "provenance": {"num_scenes": num_scenes, "seed": seed,
                                                           "pokes": ds.stats["pokes"], "explore": jsonable(ex)}})
    return {"kind": "where2act", **result, "travel": ds.travel, "data": ds.stats}


def load_release(directory: str | Path) -> tuple[where2act.Where2ActConfig, dict, dict[str, float]]:
    """-> (config, float32 params, {"opening": m, "closing": m} line lengths); ``FileNotFoundError`` naming the
    missing file, ``ValueError`` when the weights do not match the config."""
    cfg, params, meta = release.load_release(
        directory, RELEASE_NAME, where2act.Where2ActConfig, where2act.init_params,
        "train it with `vidbot train where2act --out-dir RUN` and copy RUN/release here")
    return cfg, params, {k: float(v) for k, v in meta["travel"].items()}
