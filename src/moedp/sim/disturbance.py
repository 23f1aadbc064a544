"""The paper's disturbance: put a grasped object back where it started, once.

Protocol: once the named object is grasped (both finger pads touch it) and lifted
``lift_height`` above its initial height, wait ``delay`` control steps while it stays
in hand, then teleport it to its initial pose with zero velocity. It fires at most once
per episode and only while the object is still held, i.e. before it can be placed.
"""

from __future__ import annotations

from dataclasses import dataclass

from moedp.sim.world import World


@dataclass
class Disturbance:
    object_name: str
    delay: int = 5  # control steps (20 Hz) after the lift is detected
    lift_height: float = 0.03  # m above the initial height

    def reset(self, world: World) -> None:
        """Record the object's initial pose; call after the scene has been placed."""
        self._initial_pos = world.pos(self.object_name)
        self._initial_quat = world.quat(self.object_name)
        self._lifted_at: int | None = None
        self.fired = False
        self.fired_at: int | None = None

    def step(self, world: World, step: int) -> bool:
        """Check the trigger after a physics step; returns True on the step it fires."""
        if self.fired:
            return False
        held = world.is_grasped(self.object_name)
        lifted = world.pos(self.object_name)[2] > self._initial_pos[2] + self.lift_height
        if not held:
            self._lifted_at = None  # dropped before the delay ran out: wait for the next lift
            return False
        if self._lifted_at is None:
            if lifted:
                self._lifted_at = step
            return False
        if step - self._lifted_at < self.delay:
            return False
        world.set_pose(self.object_name, self._initial_pos, self._initial_quat)
        self.fired, self.fired_at = True, step
        return True

    def info(self) -> dict:
        return {"object": self.object_name, "fired": self.fired, "step": self.fired_at}


NO_DISTURBANCE_INFO = {"object": None, "fired": False, "step": None}
