"""The inference API: observation + instruction -> ranked 3D affordances (§3.3, Fig. 2).

``predict`` runs, inside one jit for fixed shapes and batched over observations:
coarse (goal + contact heatmaps -> GMM samples lifted to 3D) -> contact normal (PCA + 2-means on the depth) ->
guidance scene (goal candidates, gripper points at the grasp pose, guidance TSDF) -> fine model (observation
context once, then the guided ``lax.scan`` sampler over N samples) -> per-term costs -> ranking.

Frames: every output is in the observation's camera frame (OpenCV axes), metres.

Ablations (Table 2): V1 no coarse goal (the fine model gets no goal condition and J_goal is off), V2 no J_goal,
V3 no J_normal, V4 no J_collide, V5 random instead of cost ranking (``AffordanceConfig.ranking`` chooses the
full model's rule: the paper's cost, or the consensus or kinematic alternative of ``vidbot_jax.ranking``).
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vidbot_jax import coarse, compile_options, diffusion, fine, guidance, ranking, tsdf
from vidbot_jax.guidance import _estimate_contact_normal
from vidbot_jax.nn.sampling import bilinear_sample

Array = jax.Array

ABLATIONS = ("full", "V1", "V2", "V3", "V4", "V5")
# factors on the verb preset's guidance weights; config_for_instruction turns them into the (traced) weights
WEIGHT_SCALE_FIELDS = ("goal_weight_scale", "collide_weight_scale", "normal_weight_scale")


@dataclasses.dataclass(frozen=True)
class AffordanceConfig:
    """Static settings of :func:`predict` (hashable)."""

    goal: coarse.GoalConfig = coarse.GoalConfig()
    contact: coarse.ContactConfig = coarse.ContactConfig()
    readout: coarse.ReadoutConfig = coarse.ReadoutConfig()
    fine: fine.FineConfig = fine.FineConfig()
    sampler: diffusion.SamplerConfig = diffusion.SamplerConfig()
    num_steps: int = 100
    guidance_resolution: int = 32  # from the verb preset (32 articulate, 128 pick): see config_for_instruction
    include_object_points: bool = False  # pick preset: the object's points travel with the gripper
    object_points: int = 2048
    hand_points: int = 2048  # points sampled on the embodiment's hand model for J_collide
    normal_window: int = 7  # pixels: the depth window of the contact-normal PCA
    # metres: only the window's points this close to a contact sample count (0: the whole window); see
    # experiments/contact_normal_error.py for what the window and radius do to the normal's error
    normal_radius: float = 0.0
    goal_ray_scales: tuple[float, ...] = (0.9, 0.95, 1.0, 1.05, 1.1)  # extra J_goal candidates on the goal ray
    collision_field_resolution: int = 32  # with sampler.cost_options.collision == "field"
    # factors on the verb preset's lambda_g, lambda_c, lambda_n (the original's presets, DESIGN §5: 1, 1, 1)
    goal_weight_scale: float = 1.0
    collide_weight_scale: float = 1.0
    normal_weight_scale: float = 1.0
    # which sample is executed (vidbot_jax.ranking): "cost" (the paper's: lowest J first), "consensus" (the
    # medoid of the displacement paths) or "kinematic" (the path nearest a line or an arc; articulate preset
    # only), with ranking_pool > 0 among the lowest-cost ranking_pool samples only
    ranking: str = "cost"
    ranking_pool: int = 0
    ablation: str = "full"

    def __post_init__(self):
        if self.ablation not in ABLATIONS:
            raise ValueError(f"ablation must be one of {ABLATIONS}; got {self.ablation!r}")
        fine.check_schedule(self.fine, self.num_steps)
        guidance.check_normal_neighbourhood(self.normal_window, self.normal_radius, prefix="normal_")
        ranking.check_ranking(self.ranking, self.ranking_pool)
        for name in WEIGHT_SCALE_FIELDS:
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0; got {v}")


_DEFAULT_WEIGHT_SCALES = {f.name: f.default for f in dataclasses.fields(AffordanceConfig)
                          if f.name in WEIGHT_SCALE_FIELDS}


def config_for_instruction(instruction: str, base: AffordanceConfig = AffordanceConfig()) -> tuple[
        AffordanceConfig, guidance.GuidanceWeights]:
    """The verb preset (DESIGN §5) applied to ``base``: its TSDF resolution and object points, and its weights
    times ``base``'s ``*_weight_scale`` factors. The ``kinematic`` ranking holds for the articulate preset only
    (its parts have one DoF); the pick preset's objects move freely, so it ranks those by cost."""
    preset = guidance.preset_for_instruction(instruction)
    rank = "cost" if base.ranking == "kinematic" and preset.name != guidance.ARTICULATE.name else base.ranking
    cfg = dataclasses.replace(base, guidance_resolution=preset.tsdf_resolution,
                              include_object_points=preset.include_object_points, ranking=rank)
    w = preset.weights
    return cfg, w.replace(goal=w.goal * base.goal_weight_scale, collide=w.collide * base.collide_weight_scale,
                          normal=w.normal * base.normal_weight_scale)


@struct.dataclass
class AffordanceParams:
    goal: dict
    contact: dict
    fine: dict


@struct.dataclass
class Affordance:
    """Ranked affordances for one observation (leading batch axis B when batched).

    contact_points (Nc, 3), goal_points (Ng, 3): the coarse samples; contact (3,) and goal (3,): the best ones
    (the fine model's conditions, trajectory start); normal (3,): unit surface normal at the contact facing the
    camera (the grasp approaches along -normal); trajectories (N, H, 3) sorted best first with total_cost (N,)
    and costs {goal, collide, normal, contact} (N,) each; order (N,) the sampling index of each ranked sample;
    goal_heatmap (H, W), contact_heatmap (S, S) probabilities.
    """

    contact_points: Array
    goal_points: Array
    contact: Array
    goal: Array
    normal: Array
    trajectories: Array
    total_cost: Array
    costs: dict
    order: Array
    goal_heatmap: Array
    contact_heatmap: Array


def object_crop(obs: coarse.Observation, size: int, pad_ratio: float = 1.2) -> Array:
    """(S, S, 3) float in [0, 1]: the square window around the object box, bilinearly resampled (fine model)."""
    centre = 0.5 * (obs.bbox[:2] + obs.bbox[2:])
    side = jnp.maximum(pad_ratio * jnp.max(obs.bbox[2:] - obs.bbox[:2]), 4.0)
    window = coarse.CropWindow(origin=centre - 0.5 * side, scale=side / size)
    grid = coarse.crop_pixel_grid(window, size)
    return bilinear_sample(obs.rgb.astype(jnp.float32) / 255.0, grid, mode="constant", cval=0.0)


def _object_points(obs: coarse.Observation, n: int, key: Array) -> Array:
    """(n, 3) camera-frame points of the object (mask pixels with depth), drawn with replacement."""
    from vidbot_jax import geometry

    pts = geometry.backproject_depth(obs.depth, obs.K).reshape(-1, 3)
    w = (obs.mask & (obs.depth > 0)).reshape(-1).astype(jnp.float32)
    idx = jax.random.choice(key, pts.shape[0], (n,), p=w / jnp.maximum(jnp.sum(w), 1.0))
    return pts[idx]


def _goal_candidates(goal: coarse.PointSet, scales: tuple[float, ...]) -> Array:
    """GMM goal samples plus points on the best goal pixel's ray at ``scales`` times its depth."""
    ray = jnp.stack([goal.best * s for s in scales])  # the ray through the camera origin and the best goal
    return jnp.concatenate([goal.points, ray], axis=0)


def _observation_scene(obs, pred_c, pred_g, hand_grasp, key, cfg: AffordanceConfig, normal_override=None):
    """-> (guidance scene, normal, network TSDF) for one observation; ``normal_override``: optional
    ((3,) normal, () bool use) replacing the estimated one."""
    normal, _ = _estimate_contact_normal(obs.depth, obs.K, pred_c.points, pred_c.depth_found, cfg.normal_window,
                                         cfg.normal_radius)
    if normal_override is not None:
        normal = jnp.where(normal_override[1], guidance.safe_unit(normal_override[0]), normal)
    cam_from_grasp = guidance.grasp_frame(pred_c.best, -normal)
    hand = guidance.place_points(hand_grasp, cam_from_grasp)
    depth_guide = obs.depth
    if cfg.include_object_points:
        # The portable object moves with the gripper: its points join the hand model, its pixels leave the TSDF.
        hand = jnp.concatenate([hand, _object_points(obs, cfg.object_points, key)], axis=0)
        depth_guide = jnp.where(obs.mask, 0.0, obs.depth)
    h, w = obs.depth.shape
    lo, hi = tsdf.frustum_cube_bounds(obs.K, h, w)
    vol0 = tsdf.empty_volume(lo, hi, cfg.guidance_resolution)
    guide_vol = tsdf.integrate(vol0, depth_guide, obs.K, jnp.eye(4), unknown_free=False)
    net0 = tsdf.empty_volume(lo, hi, cfg.fine.tsdf_resolution)
    net_vol = tsdf.integrate(net0, obs.depth, obs.K, jnp.eye(4), unknown_free=True)
    goals = _goal_candidates(pred_g, cfg.goal_ray_scales)
    scene = guidance.GuidanceScene(
        goals=goals, goal_valid=jnp.ones(goals.shape[:1], bool), contacts=pred_c.points,
        contact_valid=pred_c.depth_found, normal=normal, hand_points=hand, volume=guide_vol,
    )
    return scene, normal, net_vol


# the ablations that only zero one guidance weight (the full model's program otherwise); V1 also drops J_goal
# with the goal predictor
_WEIGHT_ONLY_ABLATIONS = {"V2": "goal", "V3": "normal", "V4": "collide"}


def _ablated(weights: guidance.GuidanceWeights, ablation: str) -> guidance.GuidanceWeights:
    term = "goal" if ablation == "V1" else _WEIGHT_ONLY_ABLATIONS.get(ablation)
    return weights if term is None else weights.replace(**{term: 0.0})


def predict(
    params: AffordanceParams,
    obs: coarse.Observation,
    hand_points: Array,
    key: Array,
    weights: guidance.GuidanceWeights,
    config: AffordanceConfig,
    goal_points: Array | None = None,
    use_goal_points: Array | None = None,
    goal_condition: Array | None = None,
    contact_condition: Array | None = None,
    use_contact_condition: Array | None = None,
    normal_condition: Array | None = None,
    path_points: Array | None = None,
    use_path_points: Array | None = None,
) -> Affordance:
    """Batched inference: ``obs`` with leading axis B -> :class:`Affordance` with leading axis B.

    Args:
      params: coarse (goal, contact) and fine parameters.
      obs: observations (``coarse.make_observation`` builds and validates one; stack for a batch).
      hand_points: (P, 3) the embodiment's hand-model surface points in its grasp frame (+z = approach).
      key: PRNG key; observation i uses ``fold_in(key, i)``, so results do not depend on the batch size.
      weights: guidance weights (traced; the verb preset's by default, see :func:`config_for_instruction`).
      config: static settings (shapes, preset resolution, ablation).
      goal_points: optional (B, G, 3) camera-frame points that replace J_goal's goal candidates where
        ``use_goal_points`` (B,) bool is set (test-time guidance from a buffer of reached end points, §4.5);
        G = :func:`num_goal_candidates`. The fine model's goal condition stays the predicted goal.
      goal_condition: optional (B, 3) camera-frame point that replaces the predicted best goal as the fine
        model's goal condition (and the trajectory cube's goal; not J_goal's candidates): a diagnostic that
        isolates the fine stage from the goal predictor. Ignored by V1 (no goal conditioning).
      contact_condition: optional (B, 3) camera-frame point that replaces every contact sample and the best
        contact (the start point, the grasp normal's site, the fine model's contact condition) where
        ``use_contact_condition`` (B,) bool is set (default: every row): a diagnostic, and the contact of a
        buffer trajectory in test-time guidance (§4.5).
      normal_condition: optional (B, 3) unit surface normal at ``contact_condition`` (camera frame, facing the
        camera; the approach is its opposite) that replaces the estimated grasp normal where
        ``use_contact_condition`` is set: a remembered interaction's approach. Needs ``contact_condition``.
      path_points: optional (B, H, 3) camera-frame reference paths (H = the fine model's horizon) that J_path
        (``weights.path``) pulls the samples toward where ``use_path_points`` (B,) bool is set (default: every
        row): test-time guidance toward a remembered interaction (§4.5); it enters the ranking too.

    The ablations V2-V4 only zero a guidance weight and the ``*_weight_scale`` factors only scale the weights,
    so they run the full model's compiled program (``compiled_config``).
    """
    weights = _ablated(weights, config.ablation)
    override = None
    if goal_points is not None:
        b = obs.rgb.shape[0]
        want = (b, num_goal_candidates(config), 3)
        if tuple(np.shape(goal_points)) != want:
            raise ValueError(f"goal_points must have shape {want} (camera frame, metres); got "
                             f"{tuple(np.shape(goal_points))}")
        use_goal_points = checked_row_mask(use_goal_points, b, "use_goal_points")
        require_finite(goal_points, "goal_points")
        override = (jnp.asarray(goal_points, jnp.float32), use_goal_points)
    if goal_condition is not None:
        goal_condition = checked_points(goal_condition, obs.rgb.shape[0], "goal_condition")
    if contact_condition is not None:
        b = obs.rgb.shape[0]
        use = checked_row_mask(use_contact_condition, b, "use_contact_condition")
        normal = None if normal_condition is None else checked_points(normal_condition, b, "normal_condition")
        contact_condition = (checked_points(contact_condition, b, "contact_condition"), use, normal)
    elif use_contact_condition is not None or normal_condition is not None:
        raise ValueError("use_contact_condition and normal_condition need contact_condition")
    path = None
    if path_points is not None:
        b = obs.rgb.shape[0]
        want = (b, config.fine.horizon, 3)
        if tuple(np.shape(path_points)) != want:
            raise ValueError(f"path_points must have shape {want} (B, horizon, 3; camera frame, metres); got "
                             f"{tuple(np.shape(path_points))}")
        require_finite(path_points, "path_points")
        path = (jnp.asarray(path_points, jnp.float32), checked_row_mask(use_path_points, b, "use_path_points"))
    elif use_path_points is not None:
        raise ValueError("use_path_points needs path_points")
    return _predict(params, obs, hand_points, key, weights, compiled_config(config), override, goal_condition,
                    contact_condition, path)


def compiled_config(config: AffordanceConfig) -> AffordanceConfig:
    """The static argument ``_predict`` is compiled for: ``config`` without what acts only through the (traced)
    weights, i.e. the ablations V2-V4 as "full" (``_ablated`` zeroed their weight) and the weight-scale factors
    at their defaults. Configs that differ only there share one compiled program and every number."""
    ablation = "full" if config.ablation in _WEIGHT_ONLY_ABLATIONS else config.ablation
    return dataclasses.replace(config, ablation=ablation, **_DEFAULT_WEIGHT_SCALES)


def require_finite(x, name: str) -> None:
    """Raises on NaN / inf in a concrete array (a traced one cannot be inspected here)."""
    if not isinstance(x, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(x))):
        raise ValueError(f"{name} contains NaN or inf values")


def checked_row_mask(use, b: int, name: str) -> Array:
    """A (B,) bool per-row switch, validated (None: every row) -> bool array."""
    if use is None:
        return jnp.ones((b,), bool)
    if tuple(np.shape(use)) != (b,):
        raise ValueError(f"{name} must have shape ({b},); got {tuple(np.shape(use))}")
    return jnp.asarray(use, bool)


def checked_points(x, b: int, name: str) -> Array:
    """A (B, 3) camera-frame point override, validated -> float32."""
    if tuple(np.shape(x)) != (b, 3):
        raise ValueError(f"{name} must have shape ({b}, 3) (camera frame, metres); got {tuple(np.shape(x))}")
    require_finite(x, name)
    return jnp.asarray(x, jnp.float32)


def num_goal_candidates(config: AffordanceConfig) -> int:
    """G: the number of J_goal candidates per observation (GMM goal samples + points on the goal ray)."""
    return config.readout.num_samples + len(config.goal_ray_scales)


@partial(jax.jit, static_argnames=("config",), compiler_options=compile_options.SAMPLER)
def _predict(params, obs, hand_points, key, weights, config: AffordanceConfig, goal_override=None,
             goal_condition=None, contact_condition=None, path=None) -> Affordance:
    b = obs.rgb.shape[0]
    key_coarse, key_obs = jax.random.split(key)
    keys = jax.vmap(lambda i: jax.random.split(jax.random.fold_in(key_obs, i), 3))(jnp.arange(b))
    pred = coarse.predict_coarse(params.goal, params.contact, obs, key_coarse, goal_cfg=config.goal,
                                 contact_cfg=config.contact, readout=config.readout)
    normal_override = None
    if contact_condition is not None:
        point, use, normal_cond = contact_condition
        if normal_cond is not None:
            normal_override = (normal_cond, use)
        pc = pred.contact
        pred = pred.replace(contact=pc.replace(
            best=jnp.where(use[:, None], point, pc.best),
            points=jnp.where(use[:, None, None], point[:, None], pc.points),
            depth_found=pc.depth_found | use[:, None]))
    scene, normal, net_vol = jax.vmap(
        lambda o, c, g, k, n: _observation_scene(o, c, g, hand_points, k, config, n))(
        obs, pred.contact, pred.goal, keys[:, 0], normal_override)
    if goal_override is not None:
        points, use = goal_override
        scene = scene.replace(goals=jnp.where(use[:, None, None], points, scene.goals))
    if path is not None:
        scene = scene.replace(path=path[0], path_valid=path[1])
    contact = pred.contact.best
    goal = pred.goal.best
    use_goal = config.ablation != "V1"
    if goal_condition is not None:
        goal = goal_condition
    goal_cond = goal if use_goal else contact
    crops = jax.vmap(lambda o: object_crop(o, config.fine.object_crop))(obs)
    model = fine.FineModel(config.fine)
    ctx = model.apply(params.fine, net_vol.values, net_vol.origin, net_vol.voxel_size, crops, obs.text, goal_cond,
                      contact, method=fine.FineModel.encode)
    schedule = diffusion.cosine_schedule(config.num_steps)
    scfg = dataclasses.replace(config.sampler, horizon=config.fine.horizon)

    def one(ctx_i, scene_i, c, g, k_sample, k_rank):
        nz = fine.trajectory_normalizer(config.fine, c, g)
        if scfg.cost_options.collision == "field":
            # The trajectory stays in the cube contact +- radius, so displacements from the start do too.
            opts = scfg.cost_options
            scene_i = scene_i.replace(collision_field=guidance.collision_field(
                scene_i.hand_points, scene_i.volume, nz.radius, config.collision_field_resolution,
                margin=opts.collision_margin, outside_value=opts.outside_value,
                margin_m=opts.collision_margin_m))
        den = fine.make_denoise_fn(model, params.fine, ctx_i, nz, num_steps=schedule.num_steps)
        out = diffusion.sample(den, schedule, nz, scene_i, weights, k_sample, scfg)
        if config.ablation == "V5":
            order = jax.random.permutation(k_rank, scfg.num_samples)
        else:
            order = ranking.rank_order(out.total_cost, out.trajectories, config.ranking, config.ranking_pool)
        return jax.tree.map(lambda a: a[order], out), order

    out, order = jax.vmap(one)(ctx, scene, contact, goal_cond, keys[:, 1], keys[:, 2])
    return Affordance(
        contact_points=pred.contact.points, goal_points=pred.goal.points, contact=contact, goal=goal, normal=normal,
        trajectories=out.trajectories, total_cost=out.total_cost, costs=out.costs, order=order,
        goal_heatmap=pred.goal_heatmap, contact_heatmap=pred.contact_heatmap,
    )
