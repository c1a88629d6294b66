"""Tasks built from a user's own MJCF object.

``external_task(xml, target_joint="door_hinge", grasp_site="handle", success=(1.0, inf), goal=1.3)`` wraps the
object with our gripper (same controller, grasp equality and scoring as the benchmark) and returns a
``TaskInstance`` that the executor (both backends), the oracle, the cameras and ``vidbot eval``-style code accept.
It compiles into its own MJX program (its structure differs from the benchmark templates).

Collision setup: the target body's geoms never collide (articulated target) or collide with the scene only
(free target, condim 3); every other colliding geom becomes static scenery (``contype=1 conaffinity=0``);
geoms with ``contype = conaffinity = 0`` stay visual. Geometry that MJX cannot collide (no cylinder-box,
cylinder-mesh, ellipsoid-box... functions) raises a ValueError naming the geoms and suggesting capsules/boxes.
"""

from __future__ import annotations

import hashlib
import math
import os

import mujoco
import numpy as np

from envs import prims as P
from envs.cameras import eval_views
from envs.grippers import get_gripper
from envs.instance import PARK_GRIPPER, TaskArrays, TaskInstance, canonicalize, efc_row0_of
from envs.scene import (
    GRASP_SOLREF,
    GRIP_KP,
    LS_ITERATIONS,
    MAX_CONTACT_POINTS,
    MAX_GEOM_PAIRS,
    N_TARGET_PRIMS,
    SEG_GRIPPER,
    SEG_PART,
    SEG_SCENE,
    SOLVER_ITERATIONS,
    TIMESTEP,
    Scene,
    _gripper_body_xml,
)
from envs.tasks import TaskSpec

_TYPE = {int(mujoco.mjtGeom.mjGEOM_BOX): "box", int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
         int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule", int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder"}


def check_mjx_collisions(m: mujoco.MjModel) -> None:
    """Raises ValueError listing every colliding geom pair that MJX has no collision function for."""
    from mujoco.mjx._src import collision_driver as cd
    from mujoco.mjx._src.types import GeomType

    bad = []
    for g1, g2, _ in cd.geom_pairs(m):
        t1, t2 = sorted((int(m.geom_type[g1]), int(m.geom_type[g2])))
        if not cd.has_collision_fn(GeomType(t1), GeomType(t2)):
            n1 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g1) or f"geom #{g1}"
            n2 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g2) or f"geom #{g2}"
            bad.append(f"{n1} ({mujoco.mjtGeom(int(m.geom_type[g1])).name[7:].lower()}) - "
                       f"{n2} ({mujoco.mjtGeom(int(m.geom_type[g2])).name[7:].lower()})")
    if bad:
        raise ValueError("MJX cannot collide these geom pairs: " + "; ".join(sorted(set(bad))[:12])
                         + (" ..." if len(bad) > 12 else "") + ". Replace cylinders/ellipsoids/meshes that touch "
                         "boxes with capsules or boxes, or make visual-only geoms non-colliding "
                         "(contype=\"0\" conaffinity=\"0\").")


def _insert(xml: str, tag: str, fragment: str) -> str:
    close = f"</{tag}>"
    if close in xml:
        i = xml.rindex(close)
        return xml[:i] + fragment + xml[i:]
    j = xml.rindex("</mujoco>")
    return xml[:j] + f"<{tag}>{fragment}</{tag}>" + xml[j:]


def external_task(xml: str, *, grasp_site: str, success: tuple[float, float], goal: float,
                  target_joint: str | None = None, target_body: str | None = None, grasp_normal=None,
                  q0: float = 0.0, instruction: str = "interact with the object", gripper: str = "franka",
                  task_id: str = "X01", view_center=None, view_radius: float = 0.5) -> TaskInstance:
    """Builds a task from an MJCF file path or string.

    Args:
      xml: path to an MJCF file, or the MJCF text (the object and any scenery; a floor is not added).
      grasp_site: a site on the target body: the oracle grasp point.
      success: (lo, hi) interval on the final DoF (joint value in rad/m, or the lift height for free bodies).
      goal: DoF value the oracle drives to (lift height for free bodies).
      target_joint: name of a hinge/slide joint (articulated target), or
      target_body: name of a body with a free joint (free target).
      grasp_normal: (3,) outward surface normal at the site, target body frame (default: the site's local +z
        axis; the gripper approaches against it).
      q0: initial DoF (joint value; ignored for free bodies).
    """
    if (target_joint is None) == (target_body is None):
        raise ValueError("give exactly one of target_joint (articulated) or target_body (free object)")
    grip = get_gripper(gripper)
    spec = mujoco.MjSpec.from_file(xml) if os.path.exists(xml) else mujoco.MjSpec.from_string(xml)
    try:
        m0 = spec.compile()
    except Exception as e:
        raise ValueError(f"the MJCF does not compile: {e}") from e
    if target_joint is not None:
        jid = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_JOINT, target_joint)
        if jid < 0:
            raise ValueError(f"target_joint {target_joint!r} not found; joints: "
                             f"{[mujoco.mj_id2name(m0, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(m0.njnt)]}")
        jt = int(m0.jnt_type[jid])
        if jt not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
            raise ValueError(f"target_joint {target_joint!r} must be a hinge or slide joint")
        body = int(m0.jnt_bodyid[jid])
        attach, dof_kind = "connect", ("hinge" if jt == int(mujoco.mjtJoint.mjJNT_HINGE) else "slide")
    else:
        body = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_BODY, target_body)
        if body < 0:
            raise ValueError(f"target_body {target_body!r} not found")
        free = int(mujoco.mjtJoint.mjJNT_FREE)
        if not any(int(m0.jnt_type[j]) == free for j in range(m0.njnt) if m0.jnt_bodyid[j] == body):
            raise ValueError(f"target_body {target_body!r} needs a free joint")
        attach, dof_kind = "weld", "free"
    bname = mujoco.mj_id2name(m0, mujoco.mjtObj.mjOBJ_BODY, body)
    sid = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_SITE, grasp_site)
    if sid < 0 or m0.site_bodyid[sid] != body:
        raise ValueError(f"grasp_site {grasp_site!r} must be a site on the target body {bname!r}")
    # collision bits: target body geoms / scenery / visual
    for g in spec.geoms:
        if g.contype == 0 and g.conaffinity == 0:
            continue
        if g.parent.name == bname:
            if attach == "connect":
                g.contype, g.conaffinity = 0, 0
            else:
                g.contype, g.conaffinity, g.condim = 2, 1, 3
        else:
            g.contype, g.conaffinity, g.condim = 1, 0, 1
    base = spec.to_xml()
    eq = (f'<connect name="grasp_ext" body1="gripper" body2="{bname}" anchor="0 0 0" active="false" '
          f'solref="{GRASP_SOLREF[0]} {GRASP_SOLREF[1]}"/>' if attach == "connect" else
          f'<weld name="grasp_ext" body1="gripper" body2="{bname}" active="false" '
          f'solref="{GRASP_SOLREF[0]} {GRASP_SOLREF[1]}"/>')
    gxml = _gripper_body_xml(grip, sim=True).replace('condim="1"/>', 'condim="1" group="3"/>')
    act = "".join(f'<position name="a{a}" joint="g{a}" kp="{GRIP_KP}" ctrllimited="false"/>' for a in "xyz")
    full = _insert(base, "worldbody", gxml)
    full = _insert(full, "actuator", act)
    full = _insert(full, "equality", eq)
    if "max_contact_points" not in full:
        full = _insert(full, "custom", f'<numeric name="max_contact_points" data="{MAX_CONTACT_POINTS}"/>'
                                       f'<numeric name="max_geom_pairs" data="{MAX_GEOM_PAIRS}"/>')
    m = mujoco.MjModel.from_xml_string(full)
    m.opt.timestep = TIMESTEP
    m.opt.iterations, m.opt.ls_iterations = SOLVER_ITERATIONS, LS_ITERATIONS
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    check_mjx_collisions(m)
    canonicalize(m)
    render = _insert(full, "worldbody", '<camera name="obs" pos="0 -2 1.2" xyaxes="1 0 0 0 0 1" fovy="55"/>')
    grip_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "gripper")
    grip_qadr = int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "gx")])
    ge = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, "grasp_ext")
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, bname)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, grasp_site)
    qpos = m.qpos0.copy()
    robot = np.zeros(m.ngeom, bool)
    robot[[i for i in range(m.ngeom) if m.geom_bodyid[i] == grip_body]] = True
    objm = np.zeros(m.ngeom, bool)
    sup = np.zeros(m.ngeom, bool)
    if attach == "connect":
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, target_joint)
        part_qadr = int(m.jnt_qposadr[jid])
        qpos[part_qadr] = q0
        dof_qadr, dof_offset = part_qadr, 0.0
    else:
        jid = [j for j in range(m.njnt) if m.jnt_bodyid[j] == body][0]
        part_qadr = int(m.jnt_qposadr[jid])
        dof_qadr, dof_offset = part_qadr + 2, float(qpos[part_qadr + 2])
        q0 = 0.0
        colliding = (m.geom_contype | m.geom_conaffinity) > 0
        objm[(m.geom_bodyid == body) & colliding] = True
        d = mujoco.MjData(m)
        d.qpos[:] = qpos
        d.qpos[grip_qadr:grip_qadr + 3] = PARK_GRIPPER
        mujoco.mj_forward(m, d)
        for c in d.contact[:d.ncon]:
            if objm[c.geom1] and c.dist < 1e-3:
                sup[c.geom2] = True
            if objm[c.geom2] and c.dist < 1e-3:
                sup[c.geom1] = True
    qpos[grip_qadr:grip_qadr + 3] = PARK_GRIPPER
    # target primitives for the attachment test (nearest to the grasp site first)
    prims = []
    for i in range(m.ngeom):
        if m.geom_bodyid[i] != body:
            continue
        t = int(m.geom_type[i])
        sz = m.geom_size[i]
        if t in _TYPE:
            kind = _TYPE[t]
            size = tuple(sz) if kind == "box" else (sz[0],) if kind == "sphere" else (sz[0], sz[1])
            prims.append(P.Prim(kind, size, tuple(m.geom_pos[i]), tuple(m.geom_quat[i])))
        else:  # meshes etc.: their bounding box
            aabb = m.geom_aabb[i]
            R = P.quat_to_mat(m.geom_quat[i])
            prims.append(P.box(m.geom_pos[i] + R @ aabb[:3], aabb[3:], tuple(m.geom_quat[i])))
    if not prims:
        raise ValueError(f"the target body {bname!r} has no geoms to grasp")
    site_local = np.asarray(m.site_pos[sid], float)
    packed_all = [(float(P.sdf_prims(site_local, P.pack_prims([p], 1))), p) for p in prims]
    prims = [p for _, p in sorted(packed_all, key=lambda x: x[0])][:N_TARGET_PRIMS]
    packed = P.pack_prims(prims, N_TARGET_PRIMS)
    R_site = P.quat_to_mat(m.site_quat[sid])
    normal = np.asarray(grasp_normal, float) if grasp_normal is not None else R_site[:, 2]
    lo, hi = success
    tspec = TaskSpec(task_id, "external", instruction, "external", dof_kind, (q0, q0), float(goal),
                     float(lo), float(hi), "open" if goal > q0 else "close", "external")
    arrays = TaskArrays(
        part_body=np.int32(body), grasp_eq=np.int32(ge), efc_row0=np.int32(efc_row0_of(m, ge)),
        dof_qadr=np.int32(dof_qadr), dof_offset=np.float32(dof_offset),
        success_lo=np.float32(max(lo, -1e9)), success_hi=np.float32(min(hi, 1e9)),
        prim_type=packed["type"], prim_size=packed["size"], prim_pos=packed["pos"], prim_rot=packed["rot"],
        robot_mask=robot, object_mask=objm, support_mask=sup, break_force=np.float32(grip.break_force),
        jaw_reach=np.float32(grip.jaw_reach),
        qpos_init=qpos.astype(np.float32))
    # views around the grasp site
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    center = view_center if view_center is not None else d.site_xpos[sid]
    digest = hashlib.sha1(full.encode()).hexdigest()[:10]
    scene = Scene(template=f"external:{digest}", family="external", static=[], visual=[], part=None, obj=None,
                  wall_y=math.inf, materials=[], view_center=tuple(float(c) for c in center),
                  view_radius=float(view_radius), meta={"family": "external", "target": bname, "site": grasp_site})
    rm = mujoco.MjModel.from_xml_string(render)
    labels = np.full(rm.ngeom, SEG_SCENE, np.int32)
    labels[rm.geom_bodyid == mujoco.mj_name2id(rm, mujoco.mjtObj.mjOBJ_BODY, bname)] = SEG_PART
    labels[rm.geom_bodyid == mujoco.mj_name2id(rm, mujoco.mjtObj.mjOBJ_BODY, "gripper")] = SEG_GRIPPER
    return TaskInstance(spec=tspec, seed=0, gripper=grip, scene=scene, sim_xml=full, render_xml=render,
                        seg_labels=labels, mj_model=m, q0=float(q0), qpos_init=qpos, arrays=arrays,
                        views=eval_views(scene), grip_body=grip_body, grip_qadr=grip_qadr, part_qadr=part_qadr,
                        handle_local=site_local, normal_local=normal / np.linalg.norm(normal), attach=attach,
                        template_name=f"external:{digest}")
