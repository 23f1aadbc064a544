"""Task specification: scene, ordered subtasks, success, disturbable objects, expert.

A task is one small class (one file under ``sim/tasks/``) that subclasses `Task` and is
decorated with `register`. The env (`env.py`) builds the scene from `movables()` and
`fixtures()`, tracks `subtasks` with `SubtaskTracker`, and asks `make_expert` for the
scripted demonstrator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, ClassVar

import numpy as np

if TYPE_CHECKING:  # robosuite is imported lazily so `moedp tasks` stays light
    from moedp.sim.world import World

Predicate = Callable[["World"], bool]


@dataclass(frozen=True)
class Placement:
    """Uniform initial placement on the table, relative to the table-top centre (m, rad).

    With ``on`` (a fixture's name) the object starts on that fixture's top instead, x and y
    relative to the fixture's origin, and is kept clear of other movables only: the task
    puts the fixture where nothing else is.
    """

    x: tuple[float, float]
    y: tuple[float, float]
    yaw: tuple[float, float] = (-np.pi, np.pi)
    on: str | None = None


@dataclass(frozen=True)
class Movable:
    """A free object placed at random at reset. ``build(name)`` returns a robosuite object.

    ``placement`` None: not put on the table; the task's `Task.arrange` places it (e.g. inside
    a drawer)."""

    name: str
    build: Callable[[str], object]
    placement: Placement | None


@dataclass(frozen=True)
class Fixture:
    """An object welded to the table at ``pos`` (x, y relative to the table centre; z
    of the body origin above the table top) and ``yaw``; it may contain joints."""

    name: str
    build: Callable[[str], object]
    pos: tuple[float, float, float]
    yaw: float = 0.0


@dataclass(frozen=True)
class Subtask:
    """One stage of a task.

    ``achieved(world)`` says the stage has just been reached. Without ``lost`` the stage
    is done exactly while ``achieved`` holds. With ``lost`` the stage latches: it stays
    done until ``lost(world)`` says the world undid it (e.g. the disturbance put a picked
    object back on the table), so a regression shows up in the info.
    """

    name: str
    achieved: Predicate
    lost: Predicate | None = None


class Task:
    """Base of all task specs. Subclasses set the class attributes and override the hooks."""

    name: ClassVar[str]
    description: ClassVar[str] = ""
    horizon: ClassVar[int]  # control steps (20 Hz) before truncation
    disturbance_objects: ClassVar[tuple[str, ...]] = ()
    placing_subtasks: ClassVar[
        dict[str, str]
    ] = {}  # object -> subtask, where `placing_subtask`'s naming rule fails

    def __init__(self) -> None:
        self.subtasks: tuple[Subtask, ...] = tuple(self.build_subtasks())

    @property
    def subtask_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.subtasks)

    # --- hooks -------------------------------------------------------------------
    def movables(self) -> list[Movable]:
        raise NotImplementedError

    def fixtures(self) -> list[Fixture]:
        return []

    def build_subtasks(self) -> list[Subtask]:
        raise NotImplementedError

    def arrange(self, world: "World", rng: np.random.Generator) -> None:
        """Task-specific initial state, applied after the table placements at every reset:
        set fixture joints (a drawer that starts open) or place movables whose placement is
        None (a pod inside a drawer). Draw any randomness from ``rng``. Default: nothing."""

    def success(self, world: "World", done: list[bool]) -> bool:
        """Default: every subtask done (in any order)."""
        return all(done)

    def failed(self, world: "World") -> bool:
        """A state that ends the episode as a failure (e.g. objects in the wrong order)."""
        return False

    def make_expert(self, world: "World", seed: int | None, output_max: list[float]):
        """The scripted, closed-loop demonstrator (a `primitives.Expert`); ``output_max``
        is the OSC controller's action scaling (m, rad per unit action)."""
        raise NotImplementedError

    def placing_subtask(self, object_name: str) -> str:
        """The subtask that puts `object_name` where it belongs: the one a disturbance of that
        object interrupts (it fires while the object is held, before it can be placed), so the
        policy *recovered* when it completes this subtask after the disturbance. By name: the
        first subtask naming the object that is not its pick (`mug_on_tray`, `place_red_cube`,
        `hammer_in_drawer`); a task whose names do not say it sets `placing_subtasks`."""
        if object_name in self.placing_subtasks:
            return self.placing_subtasks[object_name]
        for name in self.subtask_names:
            if object_name in name and not name.startswith("pick_"):
                return name
        raise ValueError(
            f"task {self.name!r}: no subtask places {object_name!r}; set {type(self).__name__}"
            f".placing_subtasks (subtasks: {', '.join(self.subtask_names)})"
        )

    def __repr__(self) -> str:
        return f"<Task {self.name}: {', '.join(self.subtask_names)}>"


@dataclass
class SubtaskTracker:
    """Per-episode progress: latched subtask flags, success and failure.

    check_failure=False ignores the task's `failed()`: an order-based failure must not end an
    episode whose subtask order is commanded from outside (`moedp control`).
    """

    task: Task
    done: list[bool] = field(default_factory=list)
    has_failed: bool = False
    check_failure: bool = True

    def reset(self, world: "World") -> None:
        self.done = [False] * len(self.task.subtasks)
        self.has_failed = False
        self.update(world)

    def update(self, world: "World") -> None:
        for i, sub in enumerate(self.task.subtasks):
            if sub.lost is None:
                self.done[i] = sub.achieved(world)
            elif self.done[i]:
                self.done[i] = not sub.lost(world)
            else:
                self.done[i] = sub.achieved(world)
        self.has_failed = self.has_failed or (self.check_failure and self.task.failed(world))

    def success(self, world: "World") -> bool:
        return not self.has_failed and self.task.success(world, self.done)

    def info(self, world: "World") -> dict:
        index = next((i for i, d in enumerate(self.done) if not d), len(self.done))
        names = self.task.subtask_names
        return {
            "subtask_index": index,
            "subtask_name": names[index] if index < len(names) else "done",
            "subtasks_done": list(self.done),
            "success": self.success(world),
        }
