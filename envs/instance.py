"""Task instances: a seeded scene of a task compiled into its sim and render models, plus everything the
executor, the oracle and the cameras need (ids, masks, target primitives, initial state, views).

``build_task("T05", seed=0, gripper="franka")`` is cached; it takes a few milliseconds.
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np
from flax import struct

from envs import prims as P
from envs.cameras import CameraView, eval_views
from envs.families import build_scene
from envs.grippers import GripperSpec, get_gripper
from envs.scene import N_TARGET_PRIMS, Scene, render_xml, sim_xml
from envs.tasks import TaskSpec, get_task

PARK_GRIPPER = np.array([0.0, -3.0, 2.5])  # where the gripper waits (out of the evaluation views)


@struct.dataclass
class TaskArrays:
    """Per-task arrays the jitted executor reads (stackable across the tasks of one template).

    Attributes:
      part_body: () body id the grasp attaches to (hinge_part / slide_part / object).
      grasp_eq: () equality id of the grasp (connect for parts, weld for objects).
      efc_row0: () first MJX constraint row of that equality (connects come first, 3 rows each).
      dof_qadr: () qpos address of the task DoF (joint value, or the object's z).
      dof_offset: () subtracted from qpos[dof_qadr] to get the DoF (the rest height for free objects).
      success_lo, success_hi: () success interval on the DoF.
      prim_type, prim_size, prim_pos, prim_rot: (S,), (S, 3), (S, 3), (S, 3, 3) target primitives, part frame.
      robot_mask: (ngeom,) gripper geoms; object_mask: (ngeom,) free-object geoms.
      support_mask: (ngeom,) geoms the object rests on initially (its contacts with them never count).
      break_force: () N, grasp break-away force of the gripper.
      jaw_reach: () m, how far the gripper's jaws reach beyond its grasp point (``GripperSpec.jaw_reach``).
      qpos_init: (nq,) initial state (gripper slides filled per rollout).
    """

    part_body: np.ndarray
    grasp_eq: np.ndarray
    efc_row0: np.ndarray
    dof_qadr: np.ndarray
    dof_offset: np.ndarray
    success_lo: np.ndarray
    success_hi: np.ndarray
    prim_type: np.ndarray
    prim_size: np.ndarray
    prim_pos: np.ndarray
    prim_rot: np.ndarray
    robot_mask: np.ndarray
    object_mask: np.ndarray
    support_mask: np.ndarray
    break_force: np.ndarray
    jaw_reach: np.ndarray
    qpos_init: np.ndarray

    @property
    def prims(self) -> dict:
        return {"type": self.prim_type, "size": self.prim_size, "pos": self.prim_pos, "rot": self.prim_rot}


@dataclasses.dataclass
class TaskInstance:
    """A built task (see module docstring). Poses are world frame, metres / radians."""

    spec: TaskSpec
    seed: int
    gripper: GripperSpec
    scene: Scene
    sim_xml: str
    render_xml: str
    seg_labels: np.ndarray
    mj_model: mujoco.MjModel
    q0: float
    qpos_init: np.ndarray
    arrays: TaskArrays
    views: tuple[CameraView, ...]
    grip_body: int
    grip_qadr: int
    part_qadr: int  # joint qpos address (articulated) or the object's free-joint address
    handle_local: np.ndarray  # (3,) oracle grasp point, target body frame
    normal_local: np.ndarray  # (3,) outward surface normal there, target body frame
    attach: str  # "connect" (articulated parts) or "weld" (free objects)
    template_name: str = ""
    _render: tuple | None = None
    _kin: mujoco.MjData | None = None

    # ---------- models ----------
    @property
    def template(self) -> str:
        """Instances with the same template share one compiled MJX executor."""
        return self.template_name or self.scene.template

    @property
    def render_model(self) -> mujoco.MjModel:
        if self._render is None:
            m = mujoco.MjModel.from_xml_string(self.render_xml)
            if m.ngeom != len(self.seg_labels):
                raise RuntimeError(f"render model has {m.ngeom} geoms but {len(self.seg_labels)} labels")
            self._render = (m, mujoco.MjData(m))
        return self._render[0]

    @property
    def render_data(self) -> mujoco.MjData:
        self.render_model  # noqa: B018 - builds lazily
        return self._render[1]

    @property
    def render_grip_body(self) -> int:
        return mujoco.mj_name2id(self.render_model, mujoco.mjtObj.mjOBJ_BODY, "gripper")

    # ---------- ground truth ----------
    def part_pose(self, dof: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World (R (3, 3), t (3,)) of the target part/object body at DoF ``dof`` (default: initial), by forward
        kinematics of the sim model (joint value for parts, lift height for free objects)."""
        dof = self.q0 if dof is None else float(dof)
        if self._kin is None:
            self._kin = mujoco.MjData(self.mj_model)
        d = self._kin
        d.qpos[:] = self.qpos_init
        if self.attach == "connect":
            d.qpos[self.part_qadr] = dof
        else:
            d.qpos[self.part_qadr + 2] = float(self.arrays.dof_offset) + dof
        mujoco.mj_kinematics(self.mj_model, d)
        b = int(self.arrays.part_body)
        return d.xmat[b].reshape(3, 3).copy(), d.xpos[b].copy()

    def handle_world(self, dof: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Oracle grasp point and outward surface normal (world) at DoF ``dof``."""
        R, t = self.part_pose(dof)
        return R @ self.handle_local + t, R @ self.normal_local

    def dof_of(self, qpos: np.ndarray) -> float:
        """The task DoF of a state."""
        return float(qpos[int(self.arrays.dof_qadr)] - float(self.arrays.dof_offset))

    def initial_state(self, grasp_pos=None) -> np.ndarray:
        """(nq,) initial qpos with the gripper's grasp point at ``grasp_pos`` (default: parked)."""
        q = self.qpos_init.copy()
        q[self.grip_qadr:self.grip_qadr + 3] = PARK_GRIPPER if grasp_pos is None else grasp_pos
        return q

    def to_json(self) -> dict:
        return {"task_id": self.spec.task_id, "seed": self.seed, "gripper": self.gripper.name, "q0": self.q0,
                "scene": self.scene.meta, "views": [v.to_json() for v in self.views]}


def _ids(m: mujoco.MjModel, kind, name: str) -> int:
    i = mujoco.mj_name2id(m, kind, name)
    if i < 0:
        raise RuntimeError(f"{name!r} missing from the sim model")
    return i


def _draw_q0(spec: TaskSpec, scene: Scene, seed: int) -> float:
    lo, hi = spec.q0_range
    if scene.part is not None:
        rlo, rhi = scene.part.range
        lo, hi = max(lo, rlo), min(hi, rhi - 0.02 if hi > 0 else rhi)
        hi = max(hi, lo)
    if lo == hi:
        return float(lo)
    rng = np.random.default_rng([int(spec.task_id[1:]), int(seed), 7])
    return float(rng.uniform(lo, hi))


def efc_row0_of(m: mujoco.MjModel, eq_id: int) -> int:
    """First MJX constraint row of equality ``eq_id``: MJX lays out all connects (3 rows each, in id order),
    then all welds (6 rows each), whether active or not."""
    t = np.asarray(m.eq_type)
    connect, weld = int(mujoco.mjtEq.mjEQ_CONNECT), int(mujoco.mjtEq.mjEQ_WELD)
    if t[eq_id] == connect:
        return 3 * int(np.sum(t[:eq_id] == connect))
    if t[eq_id] == weld:
        return 3 * int(np.sum(t == connect)) + 6 * int(np.sum(t[:eq_id] == weld))
    raise ValueError(f"equality {eq_id} is neither a connect nor a weld")


def canonicalize(m: mujoco.MjModel) -> mujoco.MjModel:
    """Clears the compiler's fast-path flags (same-frame and simple-body markers) in place.

    They depend on the numbers of a scene (a geom happening to sit at its body origin), and MJX treats them as
    static, so scenes of one template would otherwise compile separately. Zero means "general case", which is
    always correct; both backends use the cleared model.
    """
    m.body_sameframe[:] = 0
    m.geom_sameframe[:] = 0
    m.site_sameframe[:] = 0
    m.body_simple[:] = 0
    m.dof_simplenum[:] = 0
    return m


@functools.lru_cache(maxsize=128)
def build_task(task_id: str, seed: int = 0, gripper: str = "franka") -> TaskInstance:
    """Builds (and caches) the instance of a task for a scene seed and a gripper."""
    spec = get_task(task_id)
    grip = get_gripper(gripper)
    scene = build_scene(spec, int(seed))
    sxml = sim_xml(scene, grip)
    rxml, labels = render_xml(scene, grip)
    m = mujoco.MjModel.from_xml_string(sxml)
    canonicalize(m)
    grip_body = _ids(m, mujoco.mjtObj.mjOBJ_BODY, "gripper")
    grip_qadr = int(m.jnt_qposadr[_ids(m, mujoco.mjtObj.mjOBJ_JOINT, "gx")])
    q0 = _draw_q0(spec, scene, seed)
    qpos = m.qpos0.copy()
    ngeom = m.ngeom
    robot = np.zeros(ngeom, bool)
    for g in ("g_palm", "g_jaw_a", "g_jaw_b"):
        robot[_ids(m, mujoco.mjtObj.mjOBJ_GEOM, g)] = True
    obj_mask = np.zeros(ngeom, bool)
    support = np.zeros(ngeom, bool)
    if scene.template == "articulated":
        kind = scene.part.kind
        part_body = _ids(m, mujoco.mjtObj.mjOBJ_BODY, f"{kind}_part")
        jid = _ids(m, mujoco.mjtObj.mjOBJ_JOINT, kind)
        part_qadr = int(m.jnt_qposadr[jid])
        grasp_eq = _ids(m, mujoco.mjtObj.mjOBJ_EQUALITY, f"grasp_{kind}")
        efc_row0 = efc_row0_of(m, grasp_eq)
        qpos[part_qadr] = q0
        dof_qadr, dof_offset = part_qadr, 0.0
        prims = scene.part.grasp_prims
    else:
        part_body = _ids(m, mujoco.mjtObj.mjOBJ_BODY, "object")
        part_qadr = int(m.jnt_qposadr[_ids(m, mujoco.mjtObj.mjOBJ_JOINT, "object_free")])
        grasp_eq = _ids(m, mujoco.mjtObj.mjOBJ_EQUALITY, "grasp_object")
        efc_row0 = efc_row0_of(m, grasp_eq)
        og = _ids(m, mujoco.mjtObj.mjOBJ_GEOM, "o_col")
        obj_mask[og] = True
        # rest the object 0.5 mm into its support so that the resting contact exists from the first step
        qpos[part_qadr:part_qadr + 3] = np.asarray(scene.obj.pos) - np.array([0, 0, 0.0005])
        qpos[part_qadr + 3:part_qadr + 7] = (1, 0, 0, 0)
        d = mujoco.MjData(m)
        d.qpos[:] = qpos
        d.qpos[grip_qadr:grip_qadr + 3] = PARK_GRIPPER
        mujoco.mj_forward(m, d)
        for c in d.contact[:d.ncon]:
            if c.geom1 == og and c.dist < 1e-3:
                support[c.geom2] = True
            elif c.geom2 == og and c.dist < 1e-3:
                support[c.geom1] = True
        if not support.any():
            raise RuntimeError(f"{spec.task_id} seed {seed}: the object rests on nothing")
        dof_qadr, dof_offset = part_qadr + 2, float(qpos[part_qadr + 2])
        prims = scene.obj.grasp_prims
    qpos[grip_qadr:grip_qadr + 3] = PARK_GRIPPER
    packed = P.pack_prims(prims[:N_TARGET_PRIMS], N_TARGET_PRIMS)
    arrays = TaskArrays(
        part_body=np.int32(part_body), grasp_eq=np.int32(grasp_eq), efc_row0=np.int32(efc_row0),
        dof_qadr=np.int32(dof_qadr), dof_offset=np.float32(dof_offset),
        success_lo=np.float32(max(spec.success_lo, -1e9)), success_hi=np.float32(min(spec.success_hi, 1e9)),
        prim_type=packed["type"], prim_size=packed["size"], prim_pos=packed["pos"], prim_rot=packed["rot"],
        robot_mask=robot, object_mask=obj_mask, support_mask=support, break_force=np.float32(grip.break_force),
        jaw_reach=np.float32(grip.jaw_reach),
        qpos_init=qpos.astype(np.float32),
    )
    tgt = scene.part if scene.part is not None else scene.obj
    return TaskInstance(spec=spec, seed=int(seed), gripper=grip, scene=scene, sim_xml=sxml, render_xml=rxml,
                        seg_labels=np.asarray(labels, np.int32), mj_model=m, q0=q0, qpos_init=qpos,
                        arrays=arrays, views=eval_views(scene), grip_body=grip_body, grip_qadr=grip_qadr,
                        part_qadr=part_qadr, handle_local=np.asarray(tgt.handle_point, float),
                        normal_local=np.asarray(tgt.handle_normal, float),
                        attach="connect" if scene.part is not None else "weld")
