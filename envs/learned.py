"""The learned VidBot policy for the benchmark: an envs ``Observation`` -> ``vidbot_jax.affordance.predict``.

Registered policies: ``vidbot`` (the full model), ``vidbot-V1`` .. ``vidbot-V5`` (the ablations of Table 2) and
the diagnostics ``vidbot-truegoal`` (the full model conditioned and guided on the true end point) and
``vidbot-truecoarse`` (also started from the true grasp point: the fine stage alone); both need the task instance.
They load the shipped checkpoint (``assets/checkpoints``, or ``$VIDBOT_CHECKPOINT``) once per process.

A policy call answers ``trials`` queries of one observation at once: the observation is batched ``trials`` times
and ``predict`` gives row k its own key (``fold_in(key, k)``), so trial k of a view is an independent draw, and
the batch costs one call. Each trial executes its best-ranked trajectory (V5: a random one of the N, which
``predict`` puts first). ``top_k`` > 1 instead returns the k best of one draw (the extended protocol's "5
trajectories per view").

The object mask given to the model is the task part's segmentation (the door / drawer with its handle, or the
free object), like the hand-object masks of the training clips; the instruction is the task's.
"""

from __future__ import annotations

import dataclasses
import os
import threading

import jax
import jax.numpy as jnp
import numpy as np

from envs.executor import Affordance
from envs.grippers import gripper_points
from envs.policies import register_policy
from envs.scene import SEG_PART

CHECKPOINT_ENV = "VIDBOT_CHECKPOINT"
CONV_IMPL_ENV = "VIDBOT_CONV_IMPL"  # optional FineConfig.conv_impl override ("xla" | "matmul"; speed only)
_LOCK = threading.Lock()
_RELEASES: dict = {}
_HANDS: dict = {}


def load_model(path: str | None = None):
    """-> (AffordanceConfig, AffordanceParams, manifest) of a release folder (cached per path), with the fine
    model's ``conv_impl`` taken from ``$VIDBOT_CONV_IMPL`` where set."""
    from vidbot_jax import pretrained
    from vidbot_jax.nn.unet1d import check_conv_impl

    path = path or os.environ.get(CHECKPOINT_ENV) or str(pretrained.default_release_dir())
    with _LOCK:
        if path not in _RELEASES:
            cfg, params, manifest = pretrained.load_release(path)
            _RELEASES[path] = (cfg, jax.device_put(params), manifest)
        cfg, params, manifest = _RELEASES[path]
    impl = os.environ.get(CONV_IMPL_ENV)
    if impl:
        try:
            check_conv_impl(impl)
        except ValueError as e:
            raise ValueError(f"${CONV_IMPL_ENV}: {e}") from None
        cfg = dataclasses.replace(cfg, fine=dataclasses.replace(cfg.fine, conv_impl=impl))
    return cfg, params, manifest


def hand_points(gripper: str, n: int) -> np.ndarray:
    key = (gripper, n)
    if key not in _HANDS:
        _HANDS[key] = gripper_points(gripper, n)
    return _HANDS[key]


def model_observation(observation, goal_cfg, text_encoder=None):
    """envs Observation -> a batch-of-1 ``vidbot_jax.coarse.Observation`` at the goal predictor's input size."""
    from vidbot_jax import coarse

    rgb, depth, K = observation.rgb, observation.depth, observation.K
    mask = np.asarray(observation.seg) == SEG_PART
    if not mask.any():
        raise ValueError(f"{observation.task_id} view {observation.view}: the task part is not visible")
    if depth.shape != (goal_cfg.height, goal_cfg.width):
        rgb, depth, K, mask = coarse.resize_observation(rgb, depth, K, goal_cfg.height, goal_cfg.width, mask)
    return coarse.make_observation(rgb, depth, K, observation.instruction, mask=mask, goal_cfg=goal_cfg,
                                   text_encoder=text_encoder)


def _model_for(instruction: str, checkpoint: str | None, base_config, ablation: str):
    """-> (config, params, weights): the release (sampler settings from ``base_config`` where given, the
    release's own goal/contact/fine parts), the ablation, and the instruction's verb preset."""
    from vidbot_jax import affordance

    cfg, params, _ = load_model(checkpoint)
    if base_config is not None:
        cfg = dataclasses.replace(base_config, goal=cfg.goal, contact=cfg.contact, fine=cfg.fine)
    cfg, weights = affordance.config_for_instruction(instruction, dataclasses.replace(cfg, ablation=ablation))
    return cfg, params, weights


def _shared_instruction(observations) -> str:
    instructions = {o.instruction for o in observations}
    if len(instructions) != 1:
        raise ValueError(f"observations must share one instruction; got {sorted(instructions)}")
    return instructions.pop()


def predict_observation(observation, key, *, trials: int = 1, ablation: str = "full", gripper: str = "franka",
                        checkpoint: str | None = None, base_config=None, goal_point=None, contact_point=None):
    """-> ``vidbot_jax.affordance.Affordance`` with leading axis ``trials`` for one envs observation.

    ``goal_point``: optional (3,) camera-frame point (metres) that replaces every J_goal candidate and the fine
    model's goal condition (a diagnostic: the true end point, see ``vidbot-truegoal``); ``contact_point``
    likewise (3,) replaces the contact samples and the best contact (``vidbot-truecoarse``)."""
    from vidbot_jax import affordance

    cfg, params, weights = _model_for(observation.instruction, checkpoint, base_config, ablation)
    obs = model_observation(observation, cfg.goal)
    batch = jax.tree.map(lambda a: np.repeat(np.asarray(a), trials, axis=0), obs)
    hands = hand_points(gripper, cfg.hand_points)

    def per_trial(p, *middle):  # (3,) -> (trials, *middle, 3)
        return None if p is None else np.broadcast_to(np.asarray(p, np.float32), (trials, *middle, 3))

    return affordance.predict(params, batch, hands, key, weights, cfg,
                              goal_points=per_trial(goal_point, affordance.num_goal_candidates(cfg)),
                              goal_condition=per_trial(goal_point), contact_condition=per_trial(contact_point))


def predict_observations(observations, key, *, ablation: str = "full", gripper: str = "franka",
                         checkpoint: str | None = None, base_config=None, goal_points=None, use_goal_points=None):
    """One ``predict`` call for several observations sharing an instruction: row j draws with predict's
    per-row stream of ``key`` (``fold_in``), so a row's result does not depend on the others.

    ``base_config``: sampler settings to use instead of the release's (its goal/contact/fine parts are the
    release's); ``goal_points`` (B, G, 3) / ``use_goal_points`` (B,): J_goal candidates to use instead of the
    predicted ones (``vidbot_jax.affordance.predict``)."""
    from vidbot_jax import affordance

    cfg, params, weights = _model_for(_shared_instruction(observations), checkpoint, base_config, ablation)
    rows = [model_observation(o, cfg.goal) for o in observations]
    batch = jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a]), *rows)
    return affordance.predict(params, batch, hand_points(gripper, cfg.hand_points), key, weights, cfg,
                              goal_points=goal_points, use_goal_points=use_goal_points)


def predict_rows(observations, keys, *, ablation: str = "full", gripper: str = "franka",
                 checkpoint: str | None = None, base_config=None, goal_points=None, use_goal_points=None,
                 contact_points=None, use_contact_points=None, contact_normals=None, path_points=None,
                 use_path_points=None, path_weight: float | None = None):
    """``predict_observations`` for several observations sharing an instruction in ONE vmapped call, row j
    drawing with its own ``keys[j]`` exactly as ``predict_observations([observations[j]], keys[j], ...)`` does
    (so a row's result depends on its key only, not on the rows beside it). ``keys`` (B,) PRNG keys;
    ``goal_points`` (B, G, 3) / ``use_goal_points`` (B,) as there; ``contact_points`` (B, 3) /
    ``use_contact_points`` (B,) / ``contact_normals`` (B, 3): ``affordance.predict``'s ``contact_condition`` /
    ``use_contact_condition`` / ``normal_condition`` per row, and ``path_points`` (B, H, 3) /
    ``use_path_points`` (B,) its J_path reference paths (camera frame, metres), ``path_weight`` J_path's
    weight (None: ``GuidanceWeights``' default). -> Affordance with leading axis B."""
    from vidbot_jax import affordance

    instruction = _shared_instruction(observations)
    keys = jnp.asarray(keys)
    if keys.shape[0] != len(observations):
        raise ValueError(f"keys needs one key per observation ({len(observations)}); got shape {keys.shape}")
    cfg, params, weights = _model_for(instruction, checkpoint, base_config, ablation)
    if path_weight is not None:
        weights = weights.replace(path=jnp.float32(path_weight))
    rows = [model_observation(o, cfg.goal) for o in observations]  # each with a leading axis of 1
    batch = jax.tree.map(lambda *a: np.stack([np.asarray(x) for x in a]), *rows)
    hand = hand_points(gripper, cfg.hand_points)
    b = len(observations)
    if contact_normals is not None and contact_points is None:
        raise ValueError("contact_normals needs contact_points")

    # predict's keyword arguments per row, checked here: predict cannot see concrete values inside vmap
    per_row = {}
    if goal_points is not None:  # its shape is checked by predict
        affordance.require_finite(goal_points, "goal_points")
        per_row.update(goal_points=jnp.asarray(goal_points, jnp.float32),
                       use_goal_points=affordance.checked_row_mask(use_goal_points, b, "use_goal_points"))
    if contact_points is not None:
        per_row.update(contact_condition=affordance.checked_points(contact_points, b, "contact_points"),
                       use_contact_condition=affordance.checked_row_mask(use_contact_points, b,
                                                                         "use_contact_points"))
    if contact_normals is not None:
        per_row.update(normal_condition=affordance.checked_points(contact_normals, b, "contact_normals"))
    if path_points is not None:  # its shape is checked by predict
        affordance.require_finite(path_points, "path_points")
        per_row.update(path_points=jnp.asarray(path_points, jnp.float32),
                       use_path_points=affordance.checked_row_mask(use_path_points, b, "use_path_points"))
    elif use_path_points is not None:
        raise ValueError("use_path_points needs path_points")
    per_row = jax.tree.map(lambda a: a[:, None], per_row)  # each row sees a batch of 1
    out = jax.vmap(lambda o, k, kw: affordance.predict(params, o, hand, k, weights, cfg, **kw))(batch, keys, per_row)
    return jax.tree.map(lambda a: a[:, 0], out)


def to_env_affordance(aff, top_k: int = 1) -> Affordance:
    """Ranked model output (leading axis B) -> the executor's Affordance: each row's best (or its ``top_k``
    best, flattened row-major), approach = the inward normal (-normal)."""
    traj = np.asarray(aff.trajectories[:, :top_k])  # (B, k, H, 3)
    b, k = traj.shape[:2]
    approach = -np.asarray(aff.normal)
    return Affordance(contact=np.repeat(np.asarray(aff.contact), k, axis=0).astype(np.float32),
                      approach=np.repeat(approach, k, axis=0).astype(np.float32),
                      trajectory=traj.reshape(b * k, *traj.shape[2:]).astype(np.float32))


def _gripper_name(task) -> str:
    """The task instance's gripper name (``franka`` without an instance)."""
    gripper = getattr(task, "gripper", "franka") if task is not None else "franka"
    return getattr(gripper, "name", gripper)


def make_policy(ablation: str = "full"):
    def policy(observation, task, key, trials: int = 1, top_k: int = 1) -> Affordance:
        gripper = _gripper_name(task)
        aff = predict_observation(observation, key, trials=trials, ablation=ablation, gripper=gripper)
        return to_env_affordance(aff, top_k)

    def many(observations, task, key, top_k: int = 1) -> list[Affordance]:
        """Several observations of one task in one call -> each one's ``top_k`` best (a list)."""
        gripper = _gripper_name(task)
        aff = predict_observations(observations, key, ablation=ablation, gripper=gripper)
        flat = to_env_affordance(aff, top_k)
        return [flat[j * top_k:(j + 1) * top_k] for j in range(len(observations))]

    policy.batched_trials = True  # one call answers several trials (see the module docstring)
    policy.many = many  # one call answers several observations (the extended protocol)
    return policy


def true_goal_point(task, cam_from_world) -> np.ndarray:
    """(3,) the true path's end point (the grasp point at the task's goal DoF), camera frame, metres."""
    from envs.policies import oracle_affordance

    return np.asarray(oracle_affordance(task, cam_from_world).trajectory[0, -1])


def make_true_input_policy(true_contact: bool):
    """Diagnostics, not methods: the model with its goal condition and J_goal's candidates replaced by the true
    end point (``vidbot-truegoal``), and with ``true_contact`` also its contact by the true grasp point
    (``vidbot-truecoarse``: the fine stage alone), so that the remaining failures are the later stages'
    (``experiments/README.md``, the coarse stage on the benchmark scenes)."""
    from envs.policies import oracle_affordance

    def policy(observation, task, key, trials: int = 1, top_k: int = 1) -> Affordance:
        gt = oracle_affordance(task, observation.cam_from_world)
        aff = predict_observation(observation, key, trials=trials, gripper=_gripper_name(task),
                                  goal_point=np.asarray(gt.trajectory[0, -1]),
                                  contact_point=np.asarray(gt.contact[0]) if true_contact else None)
        return to_env_affordance(aff, top_k)

    policy.batched_trials = True
    return policy


register_policy("vidbot")(make_policy("full"))
for _v in ("V1", "V2", "V3", "V4", "V5"):
    register_policy(f"vidbot-{_v}")(make_policy(_v))
register_policy("vidbot-truegoal")(make_true_input_policy(true_contact=False))
register_policy("vidbot-truecoarse")(make_true_input_policy(true_contact=True))
