"""Task registry: every module in `moedp.sim.tasks` is imported once, and each `Task`
subclass decorated with `register` is listed under its ``name``.

Adding a task is adding one file under ``sim/tasks/`` with a ``@register`` class.
"""

from __future__ import annotations

import importlib
import pkgutil

from moedp.sim.task import Task

_TASKS: dict[str, type[Task]] = {}
# Paper order first; tasks not listed here follow alphabetically.
PREFERRED_ORDER = (
    "table_cleanup",
    "hammer_cleanup",
    "mug_cleanup",
    "kitchen",
    "kitchen_cleanup",
    "coffee_preparation",
    "pick_two_cubes",
    "duck_place_drawer_close",
    "duck_place_bowl_transport",
)


def register(cls: type[Task]) -> type[Task]:
    if cls.name in _TASKS and _TASKS[cls.name] is not cls:
        raise ValueError(
            f"task name {cls.name!r} registered twice ({_TASKS[cls.name].__module__}, {cls.__module__})"
        )
    _TASKS[cls.name] = cls
    return cls


def _discover() -> dict[str, type[Task]]:
    import moedp.sim.tasks as package

    for module in pkgutil.iter_modules(package.__path__):
        importlib.import_module(f"{package.__name__}.{module.name}")
    return _TASKS


def task_names() -> tuple[str, ...]:
    tasks = _discover()
    first = [n for n in PREFERRED_ORDER if n in tasks]
    return tuple(first + sorted(n for n in tasks if n not in first))


def get_task(name: str) -> Task:
    tasks = _discover()
    if name not in tasks:
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(task_names())}")
    return tasks[name]()
