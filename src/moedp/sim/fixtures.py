"""Scene pieces robosuite lacks: a drawer cabinet, a mug and a hammer (MJCF in sim/assets/).

Each ``...Object`` is a robosuite ``MujocoXMLObject``, so a task adds it to its scene like any
robosuite object. `Drawer` answers the questions predicates and experts ask about a drawer
in a running scene ("how far open?", "is this point inside?", "where do I let go?") from the
live MuJoCo state, through a `World`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from robosuite.models.objects import MujocoXMLObject

ASSETS = Path(__file__).parent / "assets"


class DrawerObject(MujocoXMLObject):
    """A cabinet with one drawer on a slide joint, welded to the table; its front faces local -x.

    Origin: centre of the cabinet's bottom face. The joint ``<name>_slide`` reads how far the
    drawer is open, in metres (0 closed .. 0.22).
    """

    def __init__(self, name: str = "drawer"):
        super().__init__(
            str(ASSETS / "drawer.xml"), name=name, joints=None, obj_type="all", duplicate_collision_geoms=True
        )


class MugObject(MujocoXMLObject):
    """A light mug (0.09 kg) with its handle on local +x; origin at the centre of its bottom."""

    RIM_HEIGHT = 0.070
    WALL_RADIUS = 0.033  # radius of the middle of the cup wall, where a rim grasp pinches

    def __init__(self, name: str = "mug"):
        super().__init__(
            str(ASSETS / "mug.xml"),
            name=name,
            joints=[dict(type="free", damping="0.0005")],
            obj_type="all",
            duplicate_collision_geoms=True,
        )


class HammerObject(MujocoXMLObject):
    """A hammer lying on its side (0.22 kg), handle along local +x towards the head.

    Origin: on the handle's axis where it is best grasped. robosuite's own HammerObject stands
    upright in its frame (handle along z) and samples its size; this one lies flat as placed,
    so a yaw-only placement and the yaw of its frame (the handle's heading) mean what they say.
    """

    CENTRE = np.array([-0.01, 0.0, 0.0])  # middle of its footprint, in its frame
    HALF_HEIGHT = 0.02

    def __init__(self, name: str = "hammer"):
        super().__init__(
            str(ASSETS / "hammer.xml"),
            name=name,
            joints=[dict(type="free", damping="0.0005")],
            obj_type="all",
            duplicate_collision_geoms=True,
        )


class Drawer:
    """Geometry of a `DrawerObject` named ``name`` in a running scene (numbers from drawer.xml).

    Everything is derived from the cabinet's pose and the slide joint, so it costs a few
    array reads per call. Frames: "cabinet" is the fixture's body frame; the drawer box is the
    cabinet frame shifted by the opening along -x.
    """

    INTERIOR_X = (-0.133, 0.100)  # drawer box, front inner face .. back inner face (drawer frame)
    INTERIOR_Y = (-0.119, 0.119)
    FLOOR_Z = 0.021
    WALL_TOP_Z = 0.080
    CABINET_TOP_Z = 0.120
    CABINET_FRONT_X = -0.130  # the part of the drawer in front of this is uncovered
    HANDLE = np.array([-0.185, 0.0, 0.06])  # where the fingers pinch the knob's stem (drawer frame)
    MAX_OPENING = 0.22

    def __init__(self, name: str = "drawer"):
        self.name = name
        self.joint = f"{name}_slide"

    def opening(self, world) -> float:
        """How far the drawer is open, metres."""
        return world.joint_qpos(self.joint)

    def speed(self, world) -> float:
        """Opening speed, m/s (negative while closing)."""
        return float(world.data.joint(self.joint).qvel[0])

    def _frame(self, world) -> tuple[np.ndarray, np.ndarray]:
        """Origin and rotation of the drawer box (the cabinet frame moved out by the opening)."""
        rot = world.rotation(self.name)
        return world.pos(self.name) - self.opening(world) * rot[:, 0], rot

    def to_world(self, world, local) -> np.ndarray:
        origin, rot = self._frame(world)
        return origin + rot @ np.asarray(local, dtype=float)

    def open_direction(self, world) -> np.ndarray:
        """Unit world vector along which the drawer opens."""
        return -world.rotation(self.name)[:, 0]

    def handle_point(self, world) -> np.ndarray:
        return self.to_world(world, self.HANDLE)

    def contains(self, world, point, margin: float = 0.0, height: float = 0.07) -> bool:
        """Whether a world point lies in the drawer box: ``margin`` m in from its walls and at
        most ``height`` m above its floor (default: about its walls' height, so something
        still falling into the drawer does not count yet)."""
        origin, rot = self._frame(world)
        x, y, z = rot.T @ (np.asarray(point, dtype=float) - origin)
        return bool(
            self.INTERIOR_X[0] + margin <= x <= self.INTERIOR_X[1] - margin
            and self.INTERIOR_Y[0] + margin <= y <= self.INTERIOR_Y[1] - margin
            and self.FLOOR_Z - 0.01 <= z <= self.FLOOR_Z + height
        )

    def uncovered_length(self, world) -> float:
        """Length of drawer floor not under the cabinet top (m): the room to drop things in."""
        return max(self.opening(world) - (self.CABINET_FRONT_X - self.INTERIOR_X[0]), 0.0)

    def drop_point(self, world, height: float = 0.0) -> np.ndarray:
        """World point ``height`` m above the middle of the uncovered part of the floor."""
        x = self.INTERIOR_X[0] + self.uncovered_length(world) / 2.0
        return self.to_world(world, [x, 0.0, self.FLOOR_Z + height])

    def top_z(self, world) -> float:
        """Height of the cabinet top (world z), the highest point of the fixture but the knob."""
        return float(world.pos(self.name)[2] + self.CABINET_TOP_Z)
