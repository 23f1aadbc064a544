"""The pod coffee machine of Coffee Preparation (MJCF in sim/assets/coffee_machine.xml).

`CoffeeMachineObject` is the robosuite object (welded to the table, one hinge joint for the
lid); `CoffeeMachine` answers what predicates and the expert ask about it in a running scene
("how far is the lid open?", "where is the lid's handle?", "is the pod in the holder?", "is the
mug on the tray?") from the live MuJoCo state, through a `World`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from robosuite.models.objects import MujocoXMLObject

ASSETS = Path(__file__).parent / "assets"


class CoffeeMachineObject(MujocoXMLObject):
    """Drip tray, column, pod holder on top and a lid on a vertical hinge; front faces local -x.

    Origin: on the table at the middle of the column's front face. The joint
    ``<name>_lid_hinge`` reads how far the lid is open, in radians (0 closed .. 1.75).
    """

    def __init__(self, name: str = "coffee_machine"):
        super().__init__(
            str(ASSETS / "coffee_machine.xml"),
            name=name,
            joints=None,
            obj_type="all",
            duplicate_collision_geoms=True,
        )


class CoffeeMachine:
    """Geometry of a `CoffeeMachineObject` named ``name`` (numbers from coffee_machine.xml).

    Local points are in the machine's frame; the lid's own frame is the machine frame moved to
    the hinge pin and turned clockwise (seen from above) by the lid angle.
    """

    TRAY_CENTRE = np.array([-0.055, 0.0, 0.012])  # middle of the tray's top face
    TRAY_HALF = np.array([0.055, 0.07])
    HOLDER_FLOOR = np.array([0.05, 0.0, 0.18])  # middle of the pod holder's floor
    HOLDER_INNER_HALF = 0.031
    HOLDER_TOP_Z = 0.215  # top of the holder walls
    LID_PIN = np.array([0.086, 0.036, 0.217])
    POST = np.array([-0.066, -0.036, 0.021])  # middle of the lid's handle post (lid frame)
    TOP_Z = 0.253  # top of the post, the highest point of the machine
    LID_MAX = 1.75

    def __init__(self, name: str = "coffee_machine"):
        self.name = name
        self.joint = f"{name}_lid_hinge"

    def lid_angle(self, world) -> float:
        """How far the lid is open, radians."""
        return world.joint_qpos(self.joint)

    def to_world(self, world, local) -> np.ndarray:
        return world.pos(self.name) + world.rotation(self.name) @ np.asarray(local, dtype=float)

    def to_local(self, world, point) -> np.ndarray:
        return world.rotation(self.name).T @ (np.asarray(point, dtype=float) - world.pos(self.name))

    def pin(self, world) -> np.ndarray:
        """A world point on the lid's hinge axis (vertical)."""
        return self.to_world(world, self.LID_PIN)

    def post_point(self, world) -> np.ndarray:
        """World position of the middle of the lid's handle post, where the fingers pinch it."""
        a = self.lid_angle(world)
        c, s = np.cos(a), np.sin(a)
        x, y, z = self.POST
        turned = np.array([c * x + s * y, -s * x + c * y, z])  # clockwise by the lid angle
        return self.to_world(world, self.LID_PIN + turned)

    def holder_point(self, world, height: float = 0.0) -> np.ndarray:
        """World point ``height`` m above the middle of the holder's floor."""
        return self.to_world(world, self.HOLDER_FLOOR + [0.0, 0.0, height])

    def in_holder(self, world, point, above: float = 0.0) -> bool:
        """Whether a world point lies inside the holder: within its walls and between its floor
        and ``above`` m over the walls' top."""
        x, y, z = self.to_local(world, point) - self.HOLDER_FLOOR
        inner = self.HOLDER_INNER_HALF
        return bool(
            abs(x) <= inner
            and abs(y) <= inner
            and -0.005 <= z <= self.HOLDER_TOP_Z - self.HOLDER_FLOOR[2] + above
        )

    def on_tray(self, world, point, margin: float = 0.02) -> bool:
        """Whether a world point (an object's bottom centre) rests on the tray, ``margin`` m in from
        its edges."""
        x, y, z = self.to_local(world, point) - self.TRAY_CENTRE
        return bool(
            abs(x) <= self.TRAY_HALF[0] - margin and abs(y) <= self.TRAY_HALF[1] - margin and abs(z) < 0.01
        )

    def top_z(self, world) -> float:
        return float(world.pos(self.name)[2] + self.TOP_Z)
