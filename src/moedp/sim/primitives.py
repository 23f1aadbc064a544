"""Closed-loop waypoint primitives and the scripted expert built from them.

Every step the expert re-reads the privileged world state and picks what to do: the
first skill whose goal is not reached acts, and each skill derives its phase from the
world (object in hand? gripper open? above the target?). Nothing is replayed open-loop,
so when the disturbance puts an object back the expert simply goes and picks it again.

Building blocks, reusable by any task:
- `Servo`         pose target -> OSC_POSE delta action (7,)
- `Expert.move`   approach/move/lift: travel at a safe height, then descend
- `PickPlace`     approach, grasp, lift, move, place (release) one object
- `Pull`, `Push`  grasp a handle and drag it / push a face along a direction (drawers)
- `Press`         descend onto a point with closed fingers (buttons, knobs)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import mujoco
import numpy as np

from moedp.sim.world import World, yaw_of

Target = Callable[[World], np.ndarray]
Predicate = Callable[[World], bool]

OPEN, CLOSE = -1.0, 1.0
GRIPPER_OPEN_WIDTH = 0.07  # finger distance (m) counted as "open enough to descend"


def down_rotation(yaw: float) -> np.ndarray:
    """Grip-site orientation pointing straight down with its x axis at heading ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    x = np.array([c, s, 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.column_stack([x, np.cross(z, x), z])


def wrap_angle(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def nearest_symmetric_yaw(object_yaw: float, current_yaw: float, symmetry: float) -> float:
    """The object's yaw plus a multiple of ``symmetry`` that is closest to ``current_yaw``."""
    k = np.round((current_yaw - object_yaw) / symmetry)
    return float(object_yaw + k * symmetry)


@dataclass(frozen=True)
class Style:
    """Per-episode variation of the expert, drawn from its seed."""

    max_step: float  # m per control step
    hover: float  # m above a grasp point before descending
    carry: float  # m of clearance above obstacles while transporting
    grasp_depth: float  # m below an object's centre where the fingers close
    close_steps: int  # control steps to squeeze before lifting
    noise: float  # std of Gaussian noise added to the arm action

    @classmethod
    def sample(cls, rng: np.random.Generator) -> "Style":
        return cls(
            max_step=float(rng.uniform(0.035, 0.05)),
            hover=float(rng.uniform(0.06, 0.1)),
            carry=float(rng.uniform(0.03, 0.06)),
            grasp_depth=float(rng.uniform(0.0, 0.008)),
            close_steps=int(rng.integers(5, 9)),
            noise=float(rng.uniform(0.01, 0.05)),
        )


class Servo:
    """Turns a pose target into an OSC_POSE delta action, respecting the controller scaling."""

    def __init__(self, output_max: Sequence[float], rot_limit: float = 0.25):
        self.pos_scale = np.asarray(output_max[:3], dtype=float)
        self.rot_scale = np.asarray(output_max[3:6], dtype=float)
        self.rot_limit = rot_limit  # rad per control step
        self._quat = np.zeros(4)
        self._axis_angle = np.zeros(3)

    def action(self, world: World, pos, yaw: float, gripper: float, max_step: float) -> np.ndarray:
        delta = np.asarray(pos, dtype=float) - world.eef_pos
        dist = np.linalg.norm(delta)
        if dist > max_step:
            delta *= max_step / dist
        error = down_rotation(yaw) @ world.eef_rotation.T  # world-frame rotation still to go
        mujoco.mju_mat2Quat(self._quat, error.flatten())
        mujoco.mju_quat2Vel(self._axis_angle, self._quat, 1.0)
        rot = np.clip(self._axis_angle, -self.rot_limit, self.rot_limit)
        action = np.empty(7)
        action[:3] = np.clip(delta / self.pos_scale, -1, 1)
        action[3:6] = np.clip(rot / self.rot_scale, -1, 1)
        action[6] = gripper
        return action


class Skill:
    """One closed-loop behaviour of the expert."""

    def done(self, world: World) -> bool:
        raise NotImplementedError

    def act(self, expert: "Expert") -> np.ndarray:
        raise NotImplementedError

    def reset(self) -> None:
        """Forget per-attempt memory (called when the expert moves to another skill)."""


class Expert:
    """Runs ``skills`` in order, each until its goal holds in the world.

    ``act(obs, info)`` ignores ``obs``: the expert reads privileged state from ``world``.
    """

    def __init__(self, world: World, skills: Sequence[Skill], servo: Servo, seed: int | None):
        self.world = world
        self.skills = list(skills)
        self.servo = servo
        self.rng = np.random.default_rng(seed)
        self.style = Style.sample(self.rng)
        self._active: Skill | None = None
        self._rest: np.ndarray | None = None

    def pending_skill(self) -> Skill | None:
        """The skill `act` works on now: the first whose goal does not hold (None: all done)."""
        return next((s for s in self.skills if not s.done(self.world)), None)

    def act(self, obs=None, info=None) -> np.ndarray:
        skill = self.pending_skill()
        if skill is not self._active:
            if self._active is not None:
                self._active.reset()
            self._active = skill
        if skill is None:
            action = self.rest()
        else:
            action = skill.act(self)
        action[:6] += self.rng.normal(0.0, self.style.noise, 6)
        return np.clip(action, -1.0, 1.0)

    # --- primitives shared by skills ----------------------------------------------
    @property
    def gripper_yaw(self) -> float:
        return yaw_of(self.world.eef_rotation)

    def servo_to(self, pos, yaw: float | None, gripper: float, speed: float = 1.0) -> np.ndarray:
        """Move straight to ``pos``; ``yaw`` None keeps the current heading."""
        yaw = self.gripper_yaw if yaw is None else yaw
        return self.servo.action(self.world, pos, yaw, gripper, self.style.max_step * speed)

    def move(
        self, target, yaw: float | None, gripper: float, safe_z: float, tol: float = 0.015
    ) -> np.ndarray:
        """Approach/move/lift: rise to ``safe_z`` if far away, travel there, then descend."""
        eef = self.world.eef_pos
        target = np.asarray(target, dtype=float)
        far = np.linalg.norm(target[:2] - eef[:2]) > tol
        safe_z = max(safe_z, target[2])
        if far and eef[2] < safe_z - 0.02:
            waypoint = np.array([eef[0], eef[1], safe_z])  # lift straight up first
        elif far:
            waypoint = np.array([target[0], target[1], safe_z])
        else:
            waypoint = target
        return self.servo_to(waypoint, yaw, gripper)

    def rest(self) -> np.ndarray:
        """All skills done: hold still with the gripper open, a little above where we are."""
        if self._rest is None:
            self._rest = self.world.eef_pos + np.array([0.0, 0.0, 0.05])
        return self.servo_to(self._rest, None, OPEN, speed=0.5)


def at(world: World, target, tol_xy: float = 0.01, tol_z: float = 0.01) -> bool:
    d = world.eef_pos - target
    return bool(np.hypot(d[0], d[1]) < tol_xy and abs(d[2]) < tol_z)


class Grasp:
    """Approach an object from above with open fingers, close, squeeze.

    Shared by `PickPlace` and `Pull`. ``point(world)`` is the grasp position,
    ``yaw(world, expert)`` the gripper heading. ``step`` returns (action, squeezed):
    squeezed is True once the fingers closed on the object for ``close_steps`` steps.
    """

    def __init__(
        self,
        obj: str,
        point: Target,
        yaw: Callable[[World, "Expert"], float],
        safe_z: Callable[[Expert], float],
    ):
        self.obj, self.point, self.yaw, self.safe_z = obj, point, yaw, safe_z
        self.closing = 0

    def reset(self) -> None:
        self.closing = 0

    def step(self, expert: Expert) -> tuple[np.ndarray, bool]:
        world, style = expert.world, expert.style
        grasp_point = self.point(world)
        yaw = self.yaw(world, expert)
        if self.closing:
            self.closing += 1
            if world.is_grasped(self.obj) and self.closing > style.close_steps:
                return expert.servo_to(grasp_point, yaw, CLOSE), True
            if self.closing > style.close_steps + 8:  # closed on nothing: open and retry
                self.closing = 0
            return expert.servo_to(grasp_point, yaw, CLOSE), False
        hover = grasp_point + np.array([0.0, 0.0, style.hover])
        aligned = abs(wrap_angle(expert.gripper_yaw - yaw)) < 0.1
        opened = world.gripper_opening > GRIPPER_OPEN_WIDTH
        if opened and at(world, grasp_point, tol_xy=0.008, tol_z=0.008):
            self.closing = 1
            return expert.servo_to(grasp_point, yaw, CLOSE), False
        near_above = np.linalg.norm(world.eef_pos[:2] - grasp_point[:2]) < 0.015
        if near_above and aligned and opened:
            return expert.servo_to(grasp_point, yaw, OPEN, speed=0.6), False  # descend slowly
        return expert.move(hover, yaw, OPEN, safe_z=self.safe_z(expert)), False


class PickPlace(Skill):
    """Pick ``obj`` and release it at ``release(world)`` (the eef position to open at).

    ``placed(world)`` ends the skill; ``clearance(world)`` is the height the hand must
    keep while travelling (above container rims and other objects).
    """

    def __init__(
        self,
        obj: str,
        release: Target,
        placed: Predicate,
        clearance: Callable[[World], float],
        symmetry: float = np.pi / 2,
        grasp_point: Target | None = None,
        grasp_yaw: Callable[[World, "Expert"], float] | None = None,
    ):
        """``grasp_point`` / ``grasp_yaw`` default to the object's origin (minus the
        style's grasp depth) and its yaw modulo ``symmetry``; pass them for objects held
        elsewhere (a mug's rim, a hammer's handle)."""
        self.obj, self.release, self.placed, self.clearance = obj, release, placed, clearance
        self.grasp = Grasp(
            obj,
            point=grasp_point or (lambda w: w.pos(obj) - np.array([0.0, 0.0, self._depth])),
            yaw=grasp_yaw or (lambda w, e: nearest_symmetric_yaw(w.yaw(obj), e.gripper_yaw, symmetry)),
            safe_z=lambda e: self.clearance(e.world) + e.style.carry,
        )
        self._depth = 0.0
        self.releasing = 0

    def reset(self) -> None:
        self.grasp.reset()
        self.releasing = 0

    def done(self, world: World) -> bool:
        return self.placed(world) and not world.is_grasped(self.obj)

    def act(self, expert: Expert) -> np.ndarray:
        world = expert.world
        self._depth = expert.style.grasp_depth
        target = self.release(world)
        if self.releasing:
            self.releasing += 1
            if self.releasing > 6:  # fingers opened but the object stuck: try again
                self.releasing = 0
            return expert.servo_to(target, None, OPEN, speed=0.3)
        held = world.is_grasped(self.obj)
        if held and self.grasp.closing == 0:
            # already in hand (e.g. carried over from a previous attempt): go place it
            if at(world, target, tol_xy=0.012, tol_z=0.012):
                self.releasing = 1
                return expert.servo_to(target, None, OPEN, speed=0.3)
            return expert.move(target, None, CLOSE, safe_z=self.clearance(world) + expert.style.carry)
        action, squeezed = self.grasp.step(expert)
        if squeezed:
            self.grasp.closing = 0  # from now on the branch above carries it
        return action


class Pull(Skill):
    """Grasp a handle (an object or fixture part named ``handle``) and drag it along
    ``direction`` until ``finished(world)``; then release and back off.

    ``grip_point(world)`` is where the fingers close; ``grip_yaw`` the gripper heading.
    Use it for opening drawers (direction pointing out of the cabinet).
    """

    def __init__(
        self,
        handle: str,
        grip_point: Target,
        grip_yaw: float,
        direction,
        finished: Predicate,
        clearance: Callable[[World], float],
    ):
        self.direction = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
        self.finished, self.clearance = finished, clearance
        self.grasp = Grasp(
            handle, grip_point, yaw=lambda w, e: grip_yaw, safe_z=lambda e: clearance(e.world) + e.style.carry
        )
        self.handle, self.grip_point, self.grip_yaw = handle, grip_point, grip_yaw
        self.pulling = False

    def reset(self) -> None:
        self.grasp.reset()
        self.pulling = False

    def done(self, world: World) -> bool:
        return self.finished(world)

    def act(self, expert: Expert) -> np.ndarray:
        world = expert.world
        if self.pulling and world.is_grasped(self.handle):
            target = self.grip_point(world) + 0.05 * self.direction
            return expert.servo_to(target, self.grip_yaw, CLOSE, speed=0.5)
        self.pulling = False
        action, squeezed = self.grasp.step(expert)
        if squeezed:
            self.pulling = True
            self.grasp.reset()
        return action


class Push(Skill):
    """Push a face with closed fingers along ``direction`` until ``finished(world)``.

    ``contact_point(world)`` is the point on the face to push; the hand lines up
    ``standoff`` m behind it, at the same height, then moves through it.
    Use it for closing drawers or sliding objects.
    """

    def __init__(
        self,
        contact_point: Target,
        direction,
        finished: Predicate,
        clearance: Callable[[World], float],
        yaw: float = 0.0,
        standoff: float = 0.06,
    ):
        self.contact_point, self.finished, self.clearance = contact_point, finished, clearance
        self.direction = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
        self.yaw, self.standoff = yaw, standoff
        self.lined_up = False

    def reset(self) -> None:
        self.lined_up = False

    def done(self, world: World) -> bool:
        return self.finished(world)

    def act(self, expert: Expert) -> np.ndarray:
        world = expert.world
        point = self.contact_point(world)
        start = point - self.standoff * self.direction
        if not self.lined_up:
            if at(world, start, tol_xy=0.01, tol_z=0.015):
                self.lined_up = True
            return expert.move(start, self.yaw, CLOSE, safe_z=self.clearance(world) + expert.style.carry)
        off_line = np.linalg.norm(np.cross(world.eef_pos - start, self.direction))
        if off_line > 0.03:  # slipped off the face: line up again
            self.lined_up = False
        return expert.servo_to(point + 0.05 * self.direction, self.yaw, CLOSE, speed=0.5)


class Press(Skill):
    """Descend with closed fingers onto ``point(world)`` until ``finished(world)``."""

    def __init__(
        self, point: Target, finished: Predicate, clearance: Callable[[World], float], depth: float = 0.02
    ):
        self.point, self.finished, self.clearance, self.depth = point, finished, clearance, depth

    def done(self, world: World) -> bool:
        return self.finished(world)

    def act(self, expert: Expert) -> np.ndarray:
        world = expert.world
        point = self.point(world)
        above = point + np.array([0.0, 0.0, expert.style.hover])
        if np.linalg.norm(world.eef_pos[:2] - point[:2]) > 0.01:
            return expert.move(above, None, CLOSE, safe_z=self.clearance(world) + expert.style.carry)
        return expert.servo_to(point - np.array([0.0, 0.0, self.depth]), None, CLOSE, speed=0.4)


class Swing(Skill):
    """Grasp a handle that turns about a vertical hinge axis through ``pivot(world)`` (a lid on
    a vertical hinge, a door) and carry it round until ``finished(world)``.

    ``turn`` is the sense: +1 counter-clockwise seen from above, -1 clockwise. The fingers close
    along the handle's path (its tangent), so the hand drives the handle through the pads'
    normal forces rather than by friction, and the gripper's yaw follows the turn. Each step
    aims ``lead`` rad further round the circle. Like `drawer_common.KnobPull` it keeps going
    through a few steps in which one pad's contact flickers (the handle cannot follow the
    hand's jitter off its circle).
    """

    GRACE_STEPS = 4

    def __init__(
        self,
        handle: str,
        handle_point: Target,
        pivot: Target,
        turn: int,
        finished: Predicate,
        clearance: Callable[[World], float],
        yaw_near: float = 0.75 * np.pi,
        lead: float = 0.3,
    ):
        if turn not in (-1, 1):
            raise ValueError(f"turn must be +1 (counter-clockwise) or -1 (clockwise), got {turn!r}")
        self.handle, self.handle_point, self.pivot, self.turn = handle, handle_point, pivot, turn
        self.finished, self.clearance, self.lead = finished, clearance, lead
        self.grasp = Grasp(
            handle,
            handle_point,
            yaw=lambda w, e: self._tangent_yaw(w, yaw_near),
            safe_z=lambda e: clearance(e.world) + e.style.carry,
        )
        self.swinging = False
        self.ungripped = 0

    def reset(self) -> None:
        self.grasp.reset()
        self.swinging = False
        self.ungripped = 0

    def done(self, world: World) -> bool:
        return self.finished(world)

    def _tangent_yaw(self, world: World, near: float) -> float:
        radius = self.handle_point(world) - self.pivot(world)
        heading = float(np.arctan2(radius[1], radius[0])) + self.turn * np.pi / 2
        return nearest_symmetric_yaw(heading, near, np.pi)

    def act(self, expert: Expert) -> np.ndarray:
        world = expert.world
        held = world.is_grasped(self.handle)
        if self.swinging and (held or self.ungripped < self.GRACE_STEPS):
            self.ungripped = 0 if held else self.ungripped + 1
            pivot, point = self.pivot(world), self.handle_point(world)
            c, s = np.cos(self.turn * self.lead), np.sin(self.turn * self.lead)
            r = point - pivot
            target = pivot + np.array([c * r[0] - s * r[1], s * r[0] + c * r[1], r[2]])
            return expert.servo_to(target, self._tangent_yaw(world, expert.gripper_yaw), CLOSE, speed=0.5)
        self.swinging = False
        action, squeezed = self.grasp.step(expert)
        if squeezed:
            self.swinging = True
            self.ungripped = 0
            self.grasp.reset()
        return action
