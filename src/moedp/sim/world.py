"""Privileged, cheap access to the simulated world.

Predicates, the disturbance and the scripted expert all read the scene through a
`World`: body ids, qpos addresses and contact-geom masks are looked up once at build
time so per-step checks are a few array reads.
"""

from __future__ import annotations

import mujoco
import numpy as np


def quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.array([q[1], q[2], q[3], q[0]])


def yaw_of(rotation: np.ndarray) -> float:
    """Heading of a rotation matrix's x axis in the world xy plane."""
    return float(np.arctan2(rotation[1, 0], rotation[0, 0]))


class World:
    """Read/write view of one robosuite env's MuJoCo state, keyed by our object names.

    ``movables`` maps object name -> robosuite object with a free joint; ``fixtures``
    maps name -> robosuite object welded to the table (it may have its own joints).
    """

    def __init__(self, rs_env, movables: dict, fixtures: dict):
        self.rs_env = rs_env
        self.model: mujoco.MjModel = rs_env.sim.model._model
        self.data: mujoco.MjData = rs_env.sim.data._data
        m = self.model
        name2id = lambda kind, name: mujoco.mj_name2id(m, kind, name)  # noqa: E731

        self.movable_names = tuple(movables)
        self.fixture_names = tuple(fixtures)
        self._body = {}
        self._qpos_adr, self._qvel_adr = {}, {}
        self._geom_mask = {}
        for name, obj in {**movables, **fixtures}.items():
            self._body[name] = name2id(mujoco.mjtObj.mjOBJ_BODY, obj.root_body)
            mask = np.zeros(m.ngeom, dtype=bool)
            mask[[name2id(mujoco.mjtObj.mjOBJ_GEOM, g) for g in obj.contact_geoms]] = True
            self._geom_mask[name] = mask
        # height of each movable's origin above the surface it rests on
        self._rest_height = {name: float(-obj.bottom_offset[2]) for name, obj in movables.items()}
        for name, obj in movables.items():
            joint = name2id(mujoco.mjtObj.mjOBJ_JOINT, obj.joints[0])
            self._qpos_adr[name] = m.jnt_qposadr[joint]
            self._qvel_adr[name] = m.jnt_dofadr[joint]

        # Hinge/slide joints inside fixtures (drawers, lids, buttons): their positions go
        # into the `object` observation, in model order.
        fixture_bodies = {self._body[n]: n for n in fixtures}
        self.fixture_joints: list[str] = []
        self._joint_adr: dict[str, int] = {}
        for j in range(m.njnt):
            if m.jnt_type[j] not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
                continue
            body = m.jnt_bodyid[j]
            while body not in fixture_bodies and body != 0:
                body = m.body_parentid[body]
            if body in fixture_bodies:
                jname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
                self.fixture_joints.append(jname)
                self._joint_adr[jname] = m.jnt_qposadr[j]

        robot = rs_env.robots[0]
        gripper = robot.gripper["right"]
        self._eef_site = name2id(mujoco.mjtObj.mjOBJ_SITE, gripper.important_sites["grip_site"])
        self._eef_body = name2id(mujoco.mjtObj.mjOBJ_BODY, robot.robot_model.eef_name["right"])
        self._finger_qpos = np.array(robot._ref_gripper_joint_pos_indexes["right"])
        self._left_pad = np.zeros(m.ngeom, dtype=bool)
        self._right_pad = np.zeros(m.ngeom, dtype=bool)
        for mask, group in ((self._left_pad, "left_fingerpad"), (self._right_pad, "right_fingerpad")):
            mask[[name2id(mujoco.mjtObj.mjOBJ_GEOM, g) for g in gripper.important_geoms[group]]] = True
        self.table_top = float(rs_env.table_offset[2])

    # --- reads -------------------------------------------------------------------
    def pos(self, name: str) -> np.ndarray:
        return self.data.xpos[self._body[name]].copy()

    def quat(self, name: str) -> np.ndarray:
        """Orientation as (w, x, y, z), MuJoCo's convention."""
        return self.data.xquat[self._body[name]].copy()

    def rotation(self, name: str) -> np.ndarray:
        return self.data.xmat[self._body[name]].reshape(3, 3).copy()

    def yaw(self, name: str) -> float:
        return yaw_of(self.data.xmat[self._body[name]].reshape(3, 3))

    def speed(self, name: str) -> float:
        adr = self._qvel_adr[name]
        return float(np.linalg.norm(self.data.qvel[adr : adr + 3]))

    def rest_height(self, name: str) -> float:
        return self._rest_height[name]

    def joint_qpos(self, joint: str) -> float:
        return float(self.data.qpos[self._joint_adr[joint]])

    @property
    def eef_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._eef_site].copy()

    @property
    def eef_rotation(self) -> np.ndarray:
        """Orientation of the grip site, the frame OSC controls."""
        return self.data.site_xmat[self._eef_site].reshape(3, 3).copy()

    @property
    def eef_body_quat_xyzw(self) -> np.ndarray:
        """robosuite's ``robot0_eef_quat``: the hand body's orientation, (x, y, z, w)."""
        return quat_wxyz_to_xyzw(self.data.xquat[self._eef_body])

    @property
    def gripper_qpos(self) -> np.ndarray:
        return self.data.qpos[self._finger_qpos].copy()

    @property
    def gripper_opening(self) -> float:
        """Distance between the fingers (m): ~0.08 open, ~0 closed on air."""
        q = self.data.qpos[self._finger_qpos]
        return float(q[0] - q[1])

    def touching(self, name: str) -> np.ndarray:
        """Geom ids in contact with the named object."""
        ncon = self.data.ncon
        if ncon == 0:
            return np.empty(0, dtype=int)
        g1 = self.data.contact.geom1[:ncon]
        g2 = self.data.contact.geom2[:ncon]
        mask = self._geom_mask[name]
        return np.concatenate([g2[mask[g1]], g1[mask[g2]]])

    def is_grasped(self, name: str) -> bool:
        """Both finger pads touch the object: the rule of robosuite's ``_check_grasp``."""
        other = self.touching(name)
        return bool(self._left_pad[other].any() and self._right_pad[other].any())

    def grasped_object(self) -> str | None:
        for name in self.movable_names:
            if self.is_grasped(name):
                return name
        return None

    def inside(self, name: str, container: str, half_extents) -> bool:
        """Object centre within an axis-aligned box around the container's origin."""
        p = np.abs(self.data.xpos[self._body[name]] - self.data.xpos[self._body[container]])
        return bool((p < half_extents).all())

    # --- writes ------------------------------------------------------------------
    def set_pose(self, name: str, pos, quat_wxyz) -> None:
        """Teleport a movable object and zero its velocity (used by placement and disturbance)."""
        qa, va = self._qpos_adr[name], self._qvel_adr[name]
        self.data.qpos[qa : qa + 3] = pos
        self.data.qpos[qa + 3 : qa + 7] = quat_wxyz
        self.data.qvel[va : va + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def set_joint_qpos(self, joint: str, value: float) -> None:
        """Set a fixture joint (e.g. a drawer's slide) and zero its velocity (initial states)."""
        jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        self.data.qpos[self._joint_adr[joint]] = value
        self.data.qvel[self.model.jnt_dofadr[jid]] = 0.0
        mujoco.mj_forward(self.model, self.data)
