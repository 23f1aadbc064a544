"""Kitchen scene pieces (MJCF in sim/assets/): a stove with a rocker switch, a pot with two
side handles, a serving board, and the bread cube.

As in `fixtures.py`, each ``...Object`` is a robosuite ``MujocoXMLObject``; `Stove`, `Pot` and
`ServingBoard` answer the questions predicates and experts ask ("is the stove on?", "where is a
handle?", "does the pot stand on the hob?") from the live MuJoCo state, through a `World`.
Numbers are those of the XML files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from robosuite.models.objects import BoxObject, MujocoXMLObject

ASSETS = Path(__file__).parent / "assets"

BREAD_HALF = 0.02  # m, half the edge of the bread cube
BREAD_RGBA = (0.86, 0.66, 0.36, 1.0)


class StoveObject(MujocoXMLObject):
    """A stove welded to the table: one hob and a rocker switch on the hinge ``<name>_switch``
    (rad; -0.25 off, +0.25 on). Origin: centre of its bottom face; the switch faces local -x."""

    def __init__(self, name: str = "stove"):
        super().__init__(
            str(ASSETS / "stove.xml"), name=name, joints=None, obj_type="all", duplicate_collision_geoms=True
        )


class PotObject(MujocoXMLObject):
    """A light pot (0.17 kg) with handles along local +-x; origin at the centre of its bottom."""

    def __init__(self, name: str = "pot"):
        super().__init__(
            str(ASSETS / "pot.xml"),
            name=name,
            joints=[dict(type="free", damping="0.0005")],
            obj_type="all",
            duplicate_collision_geoms=True,
        )


class ServingBoardObject(MujocoXMLObject):
    """A round board (16 cm across, 1.2 cm thick) welded to the table; origin at its bottom centre."""

    def __init__(self, name: str = "serving_board"):
        super().__init__(
            str(ASSETS / "serving_board.xml"),
            name=name,
            joints=None,
            obj_type="all",
            duplicate_collision_geoms=True,
        )


def bread_cube(name: str) -> BoxObject:
    """A 4 cm cube of bread: light (300 kg/m^3) and grippy, like the task cubes."""
    return BoxObject(
        name=name, size=[BREAD_HALF] * 3, rgba=list(BREAD_RGBA), density=300.0, friction=(1.5, 0.005, 0.0001)
    )


def _local_to_world(world, name: str, local) -> np.ndarray:
    return world.pos(name) + world.rotation(name) @ np.asarray(local, dtype=float)


def resting_on(world, obj: str, surface_z: float, tol: float = 0.01, settled: bool = True) -> bool:
    """``obj`` (origin at its bottom) stands upright with its bottom within ``tol`` of
    ``surface_z`` and is not held; with ``settled``, it is also nearly still."""
    upright = world.rotation(obj)[2, 2] > 0.95
    level = abs(world.pos(obj)[2] - surface_z) < tol
    still = not settled or world.speed(obj) < 0.05
    return bool(upright and level and still and not world.is_grasped(obj))


def stands_on(world, obj: str, centre, tol_xy: float, settled: bool = True) -> bool:
    """``obj`` rests on the surface whose top centre is ``centre``, within ``tol_xy`` of it."""
    near = np.linalg.norm(world.pos(obj)[:2] - np.asarray(centre)[:2]) < tol_xy
    return bool(near and resting_on(world, obj, centre[2], settled=settled))


class Stove:
    """Geometry and state of a `StoveObject` named ``name`` in a running scene."""

    HOB = np.array([0.02, 0.0, 0.03])  # centre of the hob's top face (stove frame)
    HOB_RADIUS = 0.06
    TOP_Z = 0.03  # hob top above the stove's bottom
    SWITCH_TOP_Z = 0.057  # highest point of the switch (its raised end)
    ON_POINT = np.array([-0.06, 0.016, 0.055])  # top of the rocker's "on" half while it is off
    OFF_POINT = np.array([-0.06, -0.016, 0.055])  # top of the "off" half while it is on
    ON_ANGLE, OFF_ANGLE = 0.25, -0.25  # the switch's end stops
    SWITCHED = 0.15  # |angle| past which the switch counts as on (off)

    def __init__(self, name: str = "stove"):
        self.name = name
        self.joint = f"{name}_switch"

    def angle(self, world) -> float:
        return world.joint_qpos(self.joint)

    def is_on(self, world) -> bool:
        return self.angle(world) > self.SWITCHED

    def is_off(self, world) -> bool:
        return self.angle(world) < -self.SWITCHED

    def hob_centre(self, world) -> np.ndarray:
        return _local_to_world(world, self.name, self.HOB)

    def on_point(self, world) -> np.ndarray:
        return _local_to_world(world, self.name, self.ON_POINT)

    def off_point(self, world) -> np.ndarray:
        return _local_to_world(world, self.name, self.OFF_POINT)

    def top_z(self, world) -> float:
        """Height of the highest part (the switch's raised end), world z."""
        return float(world.pos(self.name)[2] + self.SWITCH_TOP_Z)

    def holds(self, world, obj: str, tol_xy: float = 0.035, settled: bool = True) -> bool:
        """``obj`` (origin at its bottom) stands on the hob, its centre within ``tol_xy`` of the
        hob's; ``settled``: and has come to rest."""
        return stands_on(world, obj, self.hob_centre(world), tol_xy, settled)


class ServingBoard:
    """Geometry of a `ServingBoardObject` named ``name`` in a running scene."""

    RADIUS = 0.08
    TOP_Z = 0.012

    def __init__(self, name: str = "serving_board"):
        self.name = name

    def centre(self, world) -> np.ndarray:
        return _local_to_world(world, self.name, [0.0, 0.0, self.TOP_Z])

    def holds(self, world, obj: str, tol_xy: float = 0.04, settled: bool = True) -> bool:
        """``obj`` (origin at its bottom) stands on the board, its centre within ``tol_xy`` of the
        board's; ``settled``: and has come to rest."""
        return stands_on(world, obj, self.centre(world), tol_xy, settled)


class Pot:
    """Geometry of a `PotObject` named ``name`` in a running scene."""

    INNER_RADIUS = 0.05
    FLOOR_Z = 0.006
    RIM_Z = 0.06
    HANDLE_Z = 0.048  # handle bars' mid height
    GRASP_RADIUS = 0.085  # where on a handle the fingers close, from the pot's axis
    HANDLE_TIP = 0.105

    def __init__(self, name: str = "pot"):
        self.name = name

    def handle_points(self, world) -> tuple[np.ndarray, np.ndarray]:
        """Grasp points on the +x and the -x handle (world)."""
        return tuple(
            _local_to_world(world, self.name, [s * self.GRASP_RADIUS, 0.0, self.HANDLE_Z])
            for s in (1.0, -1.0)
        )

    def handle_point(self, world, toward) -> np.ndarray:
        """Grasp point of the handle pointing most along the world direction ``toward`` (x, y)."""
        toward = np.asarray(toward, dtype=float)
        centre = world.pos(self.name)
        return max(self.handle_points(world), key=lambda p: float(np.dot(p[:2] - centre[:2], toward)))

    def handle_heading(self, world) -> float:
        """World heading of the handles' axis (mod pi)."""
        axis = world.rotation(self.name)[:, 0]
        return float(np.arctan2(axis[1], axis[0]))

    def rim_centre(self, world) -> np.ndarray:
        return _local_to_world(world, self.name, [0.0, 0.0, self.RIM_Z])

    def contains(self, world, point, margin: float = 0.0) -> bool:
        """Whether a world point lies inside the pot, between its floor and its rim."""
        rot = world.rotation(self.name)
        x, y, z = rot.T @ (np.asarray(point, dtype=float) - world.pos(self.name))
        return bool(np.hypot(x, y) <= self.INNER_RADIUS - margin and self.FLOOR_Z - 0.005 <= z <= self.RIM_Z)
