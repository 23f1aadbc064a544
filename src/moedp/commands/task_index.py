"""The tasks as the command checks need them, without robosuite: each task's subtasks and
disturbance objects, so that `--condition disturbed:banana` or `--order` is answered before
anything loads. A copy of the task registry (moedp.sim, ~1 s to import robosuite); a task missing
here is looked up in the registry (slower, the same answer), and tests/test_cli_voice.py fails,
printing the entry to add, when this table and the registry differ."""

from __future__ import annotations

# task -> (its subtasks, its disturbance objects), space-separated, in the registry's order
TASKS: dict[str, tuple[str, str]] = {
    "table_cleanup": (
        "pick_red_cube place_red_cube pick_green_cube place_green_cube pick_blue_cube place_blue_cube",
        "red_cube green_cube blue_cube",
    ),
    "hammer_cleanup": ("open_drawer hammer_in_drawer close_drawer", "hammer"),
    "mug_cleanup": ("open_drawer mug_in_drawer close_drawer", "mug"),
    "kitchen": ("stove_on pot_on_stove bread_in_pot pot_served stove_off", "bread pot"),
    "kitchen_cleanup": ("open_drawer hammer_in_drawer close_drawer pot_on_cabinet", "hammer"),
    "coffee_preparation": (
        "pick_mug mug_on_tray open_lid open_drawer pick_pod pod_in_holder close_lid",
        "mug",
    ),
    "pick_two_cubes": (
        "pick_green_cube place_green_cube pick_red_cube place_red_cube",
        "green_cube red_cube",
    ),
    "duck_place_drawer_close": ("pick_duck place_duck close_drawer", "duck"),
    "duck_place_bowl_transport": (
        "pick_duck place_duck pick_strawberry place_strawberry pick_bowl place_bowl",
        "duck strawberry",
    ),
}


def task_facts(name: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(subtask names, disturbance objects) of a task; ValueError naming the known tasks."""
    if name in TASKS:
        subtasks, objects = TASKS[name]
        return tuple(subtasks.split()), tuple(objects.split())
    from moedp import sim  # a task added since this table was written

    task = sim.get_task(name)
    return tuple(task.subtask_names), tuple(task.disturbance_objects)


def task_names() -> tuple[str, ...]:
    return tuple(TASKS)


def index_entry(name: str) -> str:
    """The TASKS entry of a registered task, as written above (imports the registry)."""
    from moedp import sim

    task = sim.get_task(name)
    subtasks, objects = " ".join(task.subtask_names), " ".join(task.disturbance_objects)
    return f'    "{name}": (\n        "{subtasks}",\n        "{objects}"),'
