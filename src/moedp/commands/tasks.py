"""`moedp tasks`: list the registered simulation tasks with subtasks and disturbances."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("names", nargs="*", metavar="TASK", help="tasks to show (default: all)")


def run(args: argparse.Namespace) -> int:
    from moedp.commands.checks import check_task

    for name in args.names:
        check_task(name, "")
    from moedp import sim

    for name in args.names or sim.TASK_NAMES:
        task = sim.get_task(name)
        print(f"{task.name}  (horizon {task.horizon} steps @ 20 Hz)")
        if task.description:
            print(f"  {task.description}")
        print(f"  subtasks:     {', '.join(task.subtask_names)}")
        print(f"  disturbances: {', '.join(task.disturbance_objects) or '-'}")
    return 0
