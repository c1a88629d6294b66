"""Robot learning with affordances as a prior (§4.5, Figure 6): visual goal-reaching and exploration.

An agent interacts with E environments (a task instance seen from a fixed camera) for a number of episodes. In
each episode it draws one affordance per environment from its policy, executes all of them (one vmapped MJX
program per task template, or plain MuJoCo), judges each outcome from images only, and keeps a buffer of the
interactions it judged valid:

- goal-reaching (``mode="goal"``): the agent also has an image of the object in its goal configuration; an
  interaction is valid when the final image's part mask is closer to the goal image's than to the initial
  image's (a larger IoU) and overlaps the goal's by at least ``goal_iou`` (a nearest-image success classifier:
  the goal image shows the task's goal DoF, beyond its success threshold for the hinged parts).
- exploration (``mode="explore"``): no goal; an interaction is valid when it changed the scene,
  1 - IoU(final part mask, initial part mask) >= ``change_min``. Its *coincidental success* counts the
  interactions that happen to satisfy the task's success predicate.

Buffer guidance, once an environment holds ``min_buffer`` valid interactions, with probability
``replace_prob`` per draw. ``buffer_guidance="goal"`` (the default; the paper's rule) guides where the
interaction goes:

- ``vidbot``: J_goal's goal candidates are replaced by end points drawn from the buffer (+ ``goal_jitter_m``
  Gaussian noise): test-time guidance, no retraining (``vidbot_jax.affordance.predict(goal_points=...)``).
- ``vrb``: the straight line's direction and length are those of a buffer entry, perturbed
  (``vrb_direction_noise``, ``vrb_length_noise``), from the standardised contact.

``buffer_guidance="trajectory"`` replays one buffer entry, a remembered valid interaction, drawn at random:

- ``vidbot``: the entry's contact point (+ ``contact_jitter_m`` Gaussian noise) and approach become the contact
  (the start point the sampler inpaints, the fine model's contact condition) and the grasp normal, and J_goal's
  goal candidates are its end point (+ ``goal_jitter_m`` noise)
  (``vidbot_jax.affordance.predict(goal_points=, contact_condition=, normal_condition=)``).
- ``vrb``: the entry's contact (+ the same noise) and approach, and its line's direction and length, perturbed.

(The trajectory mode was meant to let a remembered grasp be reused, since the grasp decides most outcomes; on
the 2-core CPU, 2 seeds x 6 episodes, it gained nothing over the paired control: see experiments/README.md.
Each replay samples a new path, and the path decides whether the grasp holds.)

``buffer_guidance="path"`` replays one entry as the trajectory mode does and also remembers its whole path:

- ``vidbot``: as ``"trajectory"``, plus J_path (``path_weight``) pulling every waypoint toward the entry's path
  moved to the jittered contact (``vidbot_jax.affordance.predict(path_points=)``): the model still samples, the
  buffer guides the whole path instead of its end only.
- ``vrb``: as ``"trajectory"`` (its lines are straight: the direction and length are the whole path).

Recorded per episode and environment: the task success (ground truth, never shown to the agent), the agent's
validity signal and whether the buffer guided the draw. Environment j of seed s (instance seed s, evaluation
view ``view``) draws with ``fold_in(fold_in(PRNGKey(s), episode), j)``, so a run is reproducible from its seeds
and a seed's results do not depend on the other seeds run beside it. After every episode the state is saved to
``<out_dir>/state.npz``; calling :func:`run_learning` again with the same arguments resumes from it, and
:func:`merge_saved_runs` joins runs over disjoint seeds into the run over all of them.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
from flax import struct

from envs.executor import Affordance, ExecConfig
from envs.protocol import ABLATION_TASKS
from vidbot_jax.fine import FineConfig
from vidbot_jax.guidance import GuidanceWeights

MODES = ("goal", "explore")
LEARNING_POLICIES = ("vidbot", "vrb")
BUFFER_GUIDANCE = ("goal", "trajectory", "path")


@dataclasses.dataclass(frozen=True)
class LearningConfig:
    """The episodic loop's settings (units: metres, radians; probabilities in [0, 1])."""

    mode: str = "goal"  # "goal" (visual goal-reaching) | "explore"
    episodes: int = 12
    view: int = 0  # the evaluation view every environment is seen from
    min_buffer: int = 1  # valid interactions an environment needs before its buffer guides sampling
    replace_prob: float = 0.7  # probability that a draw is guided by the buffer once it may be
    buffer_size: int = 16  # per environment; the oldest entry is overwritten when full
    goal_iou: float = 0.2  # goal reached: final part mask nearer the goal image's than the initial's, IoU >= this
    change_min: float = 0.25  # exploration: 1 - IoU(final, initial part mask) of a valid interaction
    # "goal" (end points only) | "trajectory" (contact, approach, end of one entry) | "path" (and its whole path)
    buffer_guidance: str = "goal"
    path_weight: float = GuidanceWeights.path  # J_path's weight in the path mode (see guidance.path_cost)
    goal_jitter_m: float = 0.01  # std of the noise on buffer goal points
    # Std of the noise on a replayed contact point (trajectory and path guidance). 0: the remembered grasp
    # exactly; 5 mm of noise already loses the drawer handle in most replays (experiments/README.md).
    contact_jitter_m: float = 0.0
    vrb_direction_noise: float = 0.15  # std of the perturbation added to a buffer direction (unit vector)
    vrb_length_noise: float = 0.1  # relative std of the perturbation of a buffer length
    num_samples: int = 8  # vidbot's N (diffusion samples per draw; the top-ranked one is executed)
    collision: str = "field"  # vidbot's J_collide mode
    backend: str = "mjx"  # executor: "mjx" (vmapped) or "cpu"
    gripper: str = "franka"

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"LearningConfig.mode must be one of {MODES}; got {self.mode!r}")
        if self.episodes < 1:
            raise ValueError(f"LearningConfig.episodes must be >= 1; got {self.episodes}")
        if not 0.0 <= self.replace_prob <= 1.0:
            raise ValueError(f"LearningConfig.replace_prob must be in [0, 1]; got {self.replace_prob}")
        if self.buffer_size < 1 or self.min_buffer < 1:
            raise ValueError("LearningConfig.buffer_size and min_buffer must be >= 1")
        if self.buffer_guidance not in BUFFER_GUIDANCE:
            raise ValueError(f"LearningConfig.buffer_guidance must be one of {BUFFER_GUIDANCE}; got "
                             f"{self.buffer_guidance!r}")


@struct.dataclass
class LearnerState:
    """Everything a run needs to continue (host numpy arrays; E environments, C = buffer_size, N episodes).

    contacts (E, C, 3), approaches (E, C, 3), ends (E, C, 3): the valid interactions' contact points, unit
    approach directions and end points (camera frame, metres); paths (E, C, H, 3): their paths as displacements
    from the contact (waypoint 0 is zero; resampled to H waypoints where a policy's horizon differs); total (E,)
    valid interactions seen so far (entry ``total % C`` is written next); success, valid, guided (N, E) int8:
    1 / 0, or -1 for episodes not run yet.
    """

    episode: int
    contacts: np.ndarray
    approaches: np.ndarray
    ends: np.ndarray
    paths: np.ndarray
    total: np.ndarray
    success: np.ndarray
    valid: np.ndarray
    guided: np.ndarray

    @classmethod
    def empty(cls, num_envs: int, cfg: LearningConfig, horizon: int = FineConfig.horizon) -> LearnerState:
        c = cfg.buffer_size
        blank = -np.ones((cfg.episodes, num_envs), np.int8)
        return cls(episode=0, contacts=np.zeros((num_envs, c, 3), np.float32),
                   approaches=np.zeros((num_envs, c, 3), np.float32), ends=np.zeros((num_envs, c, 3), np.float32),
                   paths=np.zeros((num_envs, c, horizon, 3), np.float32), total=np.zeros((num_envs,), np.int64),
                   success=blank, valid=blank.copy(), guided=blank.copy())

    def buffer_count(self) -> np.ndarray:
        return np.minimum(self.total, self.ends.shape[1])

    def line(self, j: int, i: int) -> tuple[np.ndarray, np.float32]:
        """Entry ``i`` of environment ``j`` as a line: (unit direction (3,), length in metres) from its contact
        to its end."""
        d = self.ends[j, i] - self.contacts[j, i]
        length = np.linalg.norm(d)
        return d / max(float(length), 1e-9), length


@dataclasses.dataclass
class Environment:
    """One task instance seen from a fixed camera, with the images the agent judges by."""

    task_id: str
    seed: int
    instance: object
    observation: object
    initial_mask: np.ndarray  # (H, W) bool: the part at the initial state
    goal_mask: np.ndarray  # (H, W) bool: the part in the goal configuration (the goal image)

    @property
    def cam_from_world(self) -> np.ndarray:
        return np.asarray(self.observation.cam_from_world, np.float32)


def goal_qpos(instance) -> np.ndarray:
    """(nq,) the initial state with the task DoF at its goal value and the gripper parked."""
    q = instance.initial_state()
    q[int(instance.arrays.dof_qadr)] = float(instance.arrays.dof_offset) + float(instance.spec.goal)
    return q


def part_mask(instance, view, qpos) -> np.ndarray:
    """(H, W) bool: the task part's pixels rendered at ``qpos`` (gripper hidden)."""
    from envs.cameras import render
    from envs.scene import SEG_PART

    return np.asarray(render(instance, view, qpos=qpos, rgb=False, depth=False)["seg"]) == SEG_PART


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1 for two empty masks)."""
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


def make_environment(task_id: str, seed: int, cfg: LearningConfig) -> Environment:
    from envs.cameras import observe
    from envs.instance import build_task

    inst = build_task(task_id, seed, cfg.gripper)
    view = inst.views[cfg.view]
    return Environment(task_id=task_id, seed=seed, instance=inst, observation=observe(inst, cfg.view),
                       initial_mask=part_mask(inst, view, inst.initial_state()),
                       goal_mask=part_mask(inst, view, goal_qpos(inst)))


def judge(env: Environment, final_qpos: np.ndarray, cfg: LearningConfig) -> bool:
    """The agent's image-only validity signal for one interaction (module docstring)."""
    final = part_mask(env.instance, env.instance.views[cfg.view], final_qpos)
    if cfg.mode == "goal":
        to_goal = mask_iou(final, env.goal_mask)
        return to_goal >= cfg.goal_iou and to_goal > mask_iou(final, env.initial_mask)
    return 1.0 - mask_iou(final, env.initial_mask) >= cfg.change_min


# ------------------------------------------------------------------------------------------------------------
# proposals
# ------------------------------------------------------------------------------------------------------------


def _buffer_guidance(state: LearnerState, j: int, key, g: int, cfg: LearningConfig) -> tuple[np.ndarray, int]:
    """-> (G goal points (G, 3), the entry whose contact guides or -1) for a guided draw of environment ``j``
    (``cfg.buffer_guidance``); camera frame, metres."""
    n = int(state.buffer_count()[j])
    k_idx, k_noise = jax.random.split(key)
    noise = np.asarray(jax.random.normal(k_noise, (g, 3))) * cfg.goal_jitter_m
    if cfg.buffer_guidance == "goal":
        idx = np.asarray(jax.random.randint(k_idx, (g,), 0, n))
        return (state.ends[j, idx] + noise).astype(np.float32), -1
    i = int(jax.random.randint(k_idx, (), 0, n))
    return (state.ends[j, i] + noise).astype(np.float32), i


def _buffer_contact(state: LearnerState, j: int, i: int, key, cfg: LearningConfig) -> np.ndarray:
    """Entry ``i``'s contact point (3,) + ``contact_jitter_m`` Gaussian noise."""
    return (state.contacts[j, i] + cfg.contact_jitter_m * np.asarray(jax.random.normal(key, (3,)))).astype(
        np.float32)


def _vidbot_draws(observations: list, js: list[int], state: LearnerState, keys: list, guided: list[bool],
                  cfg: LearningConfig) -> list[Affordance]:
    """VidBot's affordances for environments ``js`` (their ``observations`` share one task, so one
    instruction) in ONE vmapped ``predict`` call; each draws with its own key exactly as alone
    (``envs.learned.predict_rows``)."""
    from envs.learned import load_model, predict_rows, to_env_affordance
    from vidbot_jax import affordance
    from vidbot_jax.infer import reduced_config

    base = reduced_config(load_model(None)[0], num_samples=cfg.num_samples, collision=cfg.collision)
    g = affordance.num_goal_candidates(base)
    n = len(js)
    # Always pass goal and contact points (zeros where unguided) so that every case runs one compiled program.
    goals, contacts = np.zeros((n, g, 3), np.float32), np.zeros((n, 3), np.float32)
    normals = np.tile(np.asarray([0.0, 0.0, -1.0], np.float32), (n, 1))
    use_contact = np.zeros((n,), bool)
    paths = np.zeros((n, state.paths.shape[2], 3), np.float32)
    k_policy = []
    for r, (j, k, gd) in enumerate(zip(js, keys, guided, strict=True)):
        k_buffer, k_p = jax.random.split(k)
        k_policy.append(k_p)
        if gd:
            # The goal mode draws from k_buffer itself, so its runs repeat those made before the trajectory mode.
            k_goal, k_contact = jax.random.split(k_buffer) if cfg.buffer_guidance != "goal" else (k_buffer, None)
            goals[r], i = _buffer_guidance(state, j, k_goal, g, cfg)
            if i >= 0:
                contacts[r], use_contact[r] = _buffer_contact(state, j, i, k_contact, cfg), True
                normals[r] = -state.approaches[j, i]
                paths[r] = contacts[r] + state.paths[j, i]
    # The path mode's arguments are passed only there, so the other modes keep their compiled programs.
    by_path = (dict(path_points=paths, use_path_points=use_contact, path_weight=cfg.path_weight)
               if cfg.buffer_guidance == "path" else {})
    aff = predict_rows(observations, jax.numpy.stack(k_policy), gripper=cfg.gripper, base_config=base,
                       goal_points=goals, use_goal_points=np.asarray(guided, bool), contact_points=contacts,
                       use_contact_points=use_contact, contact_normals=normals, **by_path)
    out = to_env_affordance(aff, 1)
    return [Affordance(contact=out.contact[i:i + 1], approach=out.approach[i:i + 1],
                       trajectory=out.trajectory[i:i + 1]) for i in range(n)]


def propose(policy: str, env: Environment, j: int, state: LearnerState, key, guided: bool,
            cfg: LearningConfig) -> Affordance:
    """One affordance (leading dim 1, camera frame) for environment ``j``; ``guided``: use the buffer."""
    k_buffer, k_policy = jax.random.split(key)
    obs = env.observation
    if policy == "vidbot":
        return _vidbot_draws([obs], [j], state, [key], [guided], cfg)[0]
    if policy == "vrb":
        from envs.baselines import standard_contacts, vrb_affordances
        from vidbot_jax.baselines import vrb

        if not guided:
            return vrb_affordances([obs], k_policy, 1)
        k_idx, k_dir, k_len = jax.random.split(k_buffer, 3)
        i = int(jax.random.randint(k_idx, (), 0, int(state.buffer_count()[j])))
        if cfg.buffer_guidance in ("trajectory", "path"):
            contact = _buffer_contact(state, j, i, jax.random.fold_in(k_buffer, 1), cfg)[None]
            approach = state.approaches[j, i][None].astype(np.float32)
        else:
            _, contact, normal = standard_contacts([obs], jax.random.split(k_policy)[0], 1)  # as vrb_affordances
            approach = -normal
        direction, length = state.line(j, i)
        d = direction + cfg.vrb_direction_noise * np.asarray(jax.random.normal(k_dir, (3,)))
        d = d / max(float(np.linalg.norm(d)), 1e-9)
        length = length * (1.0 + cfg.vrb_length_noise * float(jax.random.normal(k_len, ())))
        traj = vrb.straight_line(jax.numpy.asarray(contact[0]), jax.numpy.asarray(d, np.float32),
                                 np.float32(max(length, 0.0)), vrb.VrbConfig().horizon)
        return Affordance(contact=contact, approach=approach, trajectory=np.asarray(traj, np.float32)[None])
    raise ValueError(f"unknown learning policy {policy!r}; valid: {', '.join(LEARNING_POLICIES)}")


# ------------------------------------------------------------------------------------------------------------
# execution
# ------------------------------------------------------------------------------------------------------------


class _Executor:
    """Executes one affordance per environment: one vmapped MJX call per task template (built once), or plain
    MuJoCo; -> (success (E,) bool, final qpos per environment)."""

    def __init__(self, envs: list[Environment], cfg: LearningConfig):
        from envs.executor import make_template_batch

        self.envs, self.cfg = envs, cfg
        self.groups: dict[str, list[int]] = {}
        for j, e in enumerate(envs):
            self.groups.setdefault(e.instance.template, []).append(j)
        self.batches = ({t: make_template_batch([envs[j].instance for j in js]) for t, js in self.groups.items()}
                        if cfg.backend == "mjx" else {})

    def __call__(self, affs: list[Affordance]) -> tuple[np.ndarray, list[np.ndarray]]:
        from envs.executor import execute_cpu, execute_mjx, validate_affordance

        n = len(self.envs)
        success = np.zeros((n,), bool)
        final: list = [None] * n
        affs = [validate_affordance(a) for a in affs]
        for t, js in self.groups.items():
            if self.cfg.backend == "mjx":
                stack = Affordance(*(np.concatenate([getattr(affs[j], f) for j in js])
                                     for f in ("contact", "approach", "trajectory")))
                cams = np.stack([self.envs[j].cam_from_world for j in js])
                r = execute_mjx(self.batches[t], np.arange(len(js)), stack, cams, ExecConfig(), record=True)
                r = r.to_numpy()
                for i, j in enumerate(js):
                    success[j], final[j] = bool(r.success[i]), np.asarray(r.qpos[i, -1])
            else:
                for j in js:
                    r = execute_cpu(self.envs[j].instance, affs[j], self.envs[j].cam_from_world, ExecConfig(),
                                    record=True)
                    success[j], final[j] = bool(r.success[0]), np.asarray(r.qpos[0, -1])
        return success, final


# ------------------------------------------------------------------------------------------------------------
# the loop
# ------------------------------------------------------------------------------------------------------------


def _record(state: LearnerState, j: int, aff: Affordance) -> LearnerState:
    c = np.asarray(aff.contact[0], np.float32)
    tau = np.asarray(aff.trajectory[0], np.float32)
    end = c + tau[-1] - tau[0]
    slot = int(state.total[j] % state.ends.shape[1])
    state.contacts[j, slot] = c
    state.approaches[j, slot] = np.asarray(aff.approach[0], np.float32)
    state.ends[j, slot] = end
    state.paths[j, slot] = resample_path(tau - tau[0], state.paths.shape[2])
    state.total[j] += 1
    return state


def resample_path(path: np.ndarray, horizon: int) -> np.ndarray:
    """(H', 3) waypoints -> (horizon, 3) by linear interpolation over the normalised time (the same ends)."""
    if path.shape[0] == horizon:
        return path.astype(np.float32)
    t_in, t_out = np.linspace(0.0, 1.0, path.shape[0]), np.linspace(0.0, 1.0, horizon)
    return np.stack([np.interp(t_out, t_in, path[:, d]) for d in range(3)], axis=-1).astype(np.float32)


def save_state(path: Path, state: LearnerState, meta: dict) -> None:
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, meta=json.dumps(meta), **{f.name: np.asarray(getattr(state, f.name))
                                             for f in dataclasses.fields(state)})
    tmp.replace(path)


def read_state(path: Path) -> tuple[LearnerState, dict]:
    """A saved run's state and the meta (policy, tasks, seeds, config) it was saved with."""
    with np.load(path) as z:
        meta = json.loads(str(z["meta"]))
        fields = {f.name: z[f.name] for f in dataclasses.fields(LearnerState)}
    fields["episode"] = int(fields["episode"])
    return LearnerState(**fields), meta


def load_state(path: Path, meta: dict) -> LearnerState:
    state, saved = read_state(path)
    if saved != meta:
        raise ValueError(f"{path} belongs to a different run ({saved}); expected {meta}: use another out_dir")
    return state


_PER_EPISODE = ("success", "valid", "guided")  # (episodes, envs); the other arrays lead with the environment


def merge_saved_runs(sources: list[str | Path], dest: str | Path) -> tuple[LearnerState, dict]:
    """Joins runs of the same loop over disjoint seeds (``<source>/state.npz`` each, e.g. seeds 0-1 run one
    day and 2-4 the next) into ``<dest>/state.npz``: the state of one run over all their seeds, in the sources'
    order, which :func:`run_learning` resumes with those seeds. Every environment's draws depend only on its
    own seed's keys, so the join equals the run over all seeds (up to the floating-point effects of a vmapped
    batch's size). The sources must share policy, tasks, config and episodes run. -> (state, meta)."""
    if not sources:
        raise ValueError("merge_saved_runs: sources is empty; give the run directories to join")
    metas, states = [], []
    for src in sources:
        path = Path(src) / "state.npz"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no saved learning state (expected a run's out_dir)")
        state, meta = read_state(path)
        metas.append(meta)
        states.append(state)
    first = metas[0]
    for src, meta, state in zip(sources, metas, states, strict=True):
        differs = [k for k in ("policy", "tasks", "config") if meta[k] != first[k]]
        if differs:
            raise ValueError(f"{src} is another loop than {sources[0]}: its {', '.join(differs)} differ "
                             f"({[meta[k] for k in differs]} vs {[first[k] for k in differs]})")
        if state.episode != states[0].episode:
            raise ValueError(f"{src} has run {state.episode} episodes and {sources[0]} {states[0].episode}: "
                             "finish (resume) the shorter run before joining them")
    seeds = [s for meta in metas for s in meta["seeds"]]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"the sources' seeds overlap ({seeds}); each seed may come from one source only")
    fields = {}
    for f in dataclasses.fields(LearnerState):
        if f.name == "episode":
            fields[f.name] = states[0].episode
        else:
            axis = 1 if f.name in _PER_EPISODE else 0
            fields[f.name] = np.concatenate([getattr(s, f.name) for s in states], axis=axis)
    merged, meta = LearnerState(**fields), {**first, "seeds": seeds}
    out = Path(dest) / "state.npz"
    out.parent.mkdir(parents=True, exist_ok=True)
    save_state(out, merged, meta)
    return merged, meta


def run_learning(policy, tasks=ABLATION_TASKS, seeds=(0, 1, 2, 3, 4), cfg: LearningConfig = LearningConfig(),
                 out_dir: str | Path | None = None, max_episodes: int | None = None,
                 progress: bool = True) -> tuple[LearnerState, list[Environment]]:
    """Runs (or resumes) the episodic loop for ``policy`` over ``tasks`` x ``seeds`` environments.

    ``policy``: "vidbot" | "vrb", or a function ``(env, j, state, key, guided, cfg) -> Affordance`` (leading dim
    1, camera frame) like :func:`propose`.

    Environment order: seed-major (``[(s, t) for s in seeds for t in tasks]``). ``max_episodes``: stop after
    this many episodes in this call (the state is saved; call again to go on). -> (state, environments).
    """
    from tqdm.auto import tqdm

    from envs.tasks import parse_tasks

    if isinstance(policy, str) and policy not in LEARNING_POLICIES:
        raise ValueError(f"unknown learning policy {policy!r}; valid: {', '.join(LEARNING_POLICIES)}")
    name = policy if isinstance(policy, str) else getattr(policy, "__name__", "custom")
    task_ids = [s.task_id for s in parse_tasks(tasks if isinstance(tasks, str) else ",".join(tasks))]
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds is empty: give at least one run seed")
    envs = [make_environment(t, s, cfg) for s in seeds for t in task_ids]
    if policy == "vidbot":
        def draw_group(js, state, keys, guided):
            return _vidbot_draws([envs[j].observation for j in js], js, state, keys, guided, cfg)
    else:  # one draw per environment (VRB, or a custom function); each a pure function of its key
        draw = (lambda *a: propose(policy, *a)) if isinstance(policy, str) else policy

        def draw_group(js, state, keys, guided):
            return [draw(envs[j], j, state, k, g, cfg) for j, k, g in zip(js, keys, guided, strict=True)]
    meta = {"policy": name, "tasks": task_ids, "seeds": seeds, "config": dataclasses.asdict(cfg)}
    path = None
    horizon = FineConfig.horizon
    if policy == "vidbot":  # the buffer keeps paths at the model's horizon (J_path compares them waypoint-wise)
        from envs.learned import load_model

        horizon = load_model(None)[0].fine.horizon
    state = LearnerState.empty(len(envs), cfg, horizon)
    if out_dir is not None:
        path = Path(out_dir) / "state.npz"
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.is_file():
            state = load_state(path, meta)
    execute = _Executor(envs, cfg)
    stop = cfg.episodes if max_episodes is None else min(cfg.episodes, state.episode + max_episodes)
    bar = tqdm(range(state.episode, stop), desc=f"{name} {cfg.mode}", disable=not progress)
    for ep in bar:
        guided, draw_keys = np.zeros((len(envs),), bool), []
        for j, env in enumerate(envs):
            key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(env.seed), ep), task_ids.index(env.task_id))
            k_guide, k_draw = jax.random.split(key)
            may = state.buffer_count()[j] >= cfg.min_buffer
            guided[j] = bool(may and float(jax.random.uniform(k_guide)) < cfg.replace_prob)
            draw_keys.append(k_draw)
        affs: list = [None] * len(envs)
        for t in task_ids:  # one group per task: its environments share an instruction (one vmapped predict)
            js = [j for j, e in enumerate(envs) if e.task_id == t]
            for j, a in zip(js, draw_group(js, state, [draw_keys[j] for j in js], [bool(guided[j]) for j in js]),
                            strict=True):
                affs[j] = a
        success, final = execute(affs)
        valid = np.asarray([judge(env, q, cfg) for env, q in zip(envs, final, strict=True)])
        for j in np.nonzero(valid)[0]:
            state = _record(state, int(j), affs[j])
        state.success[ep], state.valid[ep], state.guided[ep] = success, valid, guided
        state = state.replace(episode=ep + 1)
        bar.set_postfix(success=f"{success.mean():.2f}", valid=f"{valid.mean():.2f}")
        if path is not None:
            save_state(path, state, meta)
    return state, envs


def curves(state: LearnerState, num_seeds: int, mode: str) -> dict[str, np.ndarray]:
    """Per-seed curves over the episodes run: (S, N) arrays. ``success_rate``: fraction of the seed's
    environments solved in that episode; ``coincidental``: cumulative successes per environment (exploration's
    metric); and the zero-shot level (S,): the success rate of the draws the buffer did not guide."""
    n = state.episode
    s = state.success[:n].astype(np.float64).reshape(n, num_seeds, -1)  # (N, S, tasks)
    g = state.guided[:n].reshape(n, num_seeds, -1)
    rate = s.mean(-1).T
    coincidental = np.cumsum(s, axis=0).mean(-1).T
    unguided = np.where(g == 0, s, np.nan).reshape(n, num_seeds, -1)
    zero = np.nanmean(unguided.transpose(1, 0, 2).reshape(num_seeds, -1), axis=1)
    return {"success_rate": rate, "coincidental": coincidental, "zero_shot": zero, "mode": mode}
