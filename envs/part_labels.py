"""Simulator part-pose labels for the GAPartNet baseline (issue 8): the privileged training data GAPartNet has.

For an articulated task instance and a camera: the joint type (hinge / slide), the joint axis and a point on it
(the hinge pivot), the handle point and the DoF travel of the task, all in the camera frame (OpenCV axes,
metres), read from the MuJoCo model's kinematics. Only training scene seeds (``PART_SEED_OFFSET + i``, disjoint
from the evaluation seeds and the demonstration seeds) are used for training.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

PART_SEED_OFFSET = 2_000_000  # training scenes of the part-pose estimator (evaluation: small seeds; demos: 1e6+)
ARTICULATED_TASKS = ("T01", "T02", "T03", "T04", "T05", "T06", "T07", "T08", "T09")
JOINT_TYPES = ("hinge", "slide")


@dataclasses.dataclass(frozen=True)
class PartLabel:
    """Ground truth of the task's part in one camera frame."""

    joint_type: int  # index into JOINT_TYPES
    axis: np.ndarray  # (3,) unit joint axis (sign as in the model)
    pivot: np.ndarray  # (3,) a point on the joint axis (the hinge pivot; the slide's anchor)
    handle: np.ndarray  # (3,) the oracle grasp point
    travel: float  # |goal - q0|: radians for hinges, metres for slides


def joint_world(instance) -> tuple[int, np.ndarray, np.ndarray]:
    """(joint type index, world axis (3,), world anchor (3,)) of the task joint at the initial state."""
    if instance.attach != "connect":
        raise ValueError(f"{instance.spec.task_id} is not an articulated task (part poses exist for "
                         f"{', '.join(ARTICULATED_TASKS)})")
    m = instance.mj_model
    jid = int(np.nonzero(m.jnt_qposadr == instance.part_qadr)[0][0])
    d = mujoco.MjData(m)
    d.qpos[:] = instance.qpos_init
    mujoco.mj_kinematics(m, d)
    jt = int(m.jnt_type[jid])
    if jt not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
        raise ValueError(f"{instance.spec.task_id}: joint type {jt} is neither hinge nor slide")
    kind = 0 if jt == mujoco.mjtJoint.mjJNT_HINGE else 1
    return kind, d.xaxis[jid].copy(), d.xanchor[jid].copy()


def part_label(instance, cam_from_world) -> PartLabel:
    """The part label of ``instance`` seen from the camera ``cam_from_world`` (4, 4)."""
    kind, axis_w, anchor_w = joint_world(instance)
    T = np.asarray(cam_from_world, np.float64)
    R, t = T[:3, :3], T[:3, 3]
    handle_w, _ = instance.handle_world()
    return PartLabel(joint_type=kind, axis=(R @ axis_w).astype(np.float32),
                     pivot=(R @ anchor_w + t).astype(np.float32), handle=(R @ handle_w + t).astype(np.float32),
                     travel=float(abs(instance.spec.goal - instance.q0)))
