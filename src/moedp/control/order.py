"""Commanded subtask orders: parsing "--order" and judging an episode against it.

An order names every subtask of the task once, as 1-based numbers ("3,4,1,2"), subtask names
("pick_red_cube,place_red_cube,...") or object names, which stand for that object's subtasks in
task order ("red_cube,green_cube" == "pick_red_cube,place_red_cube,pick_green_cube,place_green_cube").
"""

from __future__ import annotations

from typing import Sequence

from moedp.errors import MoedpError

# how a commanded subtask becomes experts (`--expert-choice`); here, not in base.py, so that
# `moedp control --help` needs no torch
EXPERT_CHOICES = ("shares", "masked", "masked_top1")
# what the policy is shown during a commanded subtask (`--context`; moedp.control.context)
CONTEXTS = ("real", "demo")


class ControlError(MoedpError, ValueError):
    """A bad control option; the message names the option and what it accepts."""


def describe_subtasks(subtask_names: Sequence[str]) -> str:
    return ", ".join(f"{i + 1} {name}" for i, name in enumerate(subtask_names))


def object_subtasks(obj: str, subtask_names: Sequence[str]) -> list[int]:
    """The subtasks (0-based, task order) an object stands for: those named "..._<obj>"."""
    return [i for i, name in enumerate(subtask_names) if name.endswith("_" + obj)]


def parse_order(text: str, subtask_names: Sequence[str], option: str = "--order") -> list[int]:
    """Subtask indices (0-based) in commanded order; every subtask exactly once."""
    names = list(subtask_names)
    order: list[int] = []
    for token in (t.strip() for t in text.split(",")):
        if not token:
            continue
        if token.isdigit():
            if not 1 <= int(token) <= len(names):
                raise ControlError(
                    f"{option}: subtask number {token} is out of range 1..{len(names)}; "
                    f"subtasks: {describe_subtasks(names)}"
                )
            order.append(int(token) - 1)
        elif token in names:
            order.append(names.index(token))
        elif of_object := object_subtasks(token, names):
            order.extend(of_object)
        else:
            raise ControlError(
                f"{option}: {token!r} is not a subtask number, subtask name or object; "
                f"subtasks: {describe_subtasks(names)}"
            )
    repeated = sorted({names[i] for i in order if order.count(i) > 1})
    missing = [name for i, name in enumerate(names) if i not in order]
    if repeated or missing:
        problems = ([f"repeats {', '.join(repeated)}"] if repeated else []) + (
            [f"leaves out {', '.join(missing)}"] if missing else []
        )
        raise ControlError(
            f"{option} {text!r} {' and '.join(problems)}; expected every subtask exactly once "
            f"(subtasks: {describe_subtasks(names)})"
        )
    return order


def next_unfinished(order: Sequence[int], subtasks_done: Sequence[bool]) -> int | None:
    """The first subtask of the commanded order that is not done (None when all are)."""
    return next((i for i in order if not subtasks_done[i]), None)


def completion_order(done_steps: dict[str, int | None], commanded: Sequence[str]) -> list[str]:
    """Subtask names in the order they were first done; ties (same env step) in commanded order."""
    position = {name: k for k, name in enumerate(commanded)}
    finished = [name for name, step in done_steps.items() if step is not None]
    return sorted(finished, key=lambda name: (done_steps[name], position.get(name, len(position))))


def done_steps(episode: dict) -> dict[str, int | None]:
    """An episode record's first-done step per subtask. When the task reached its goal, a subtask
    that had not latched yet counts as done at the last step: the episode ends at the goal, and a
    place subtask waits for the object to settle (duck_place_drawer_close: the duck is in the bowl
    and released, the goal holds, place_duck latches a few steps later)."""
    steps = dict(episode["subtask_done_steps"])
    if episode["success"]:
        steps = {name: episode["steps"] if step is None else step for name, step in steps.items()}
    return steps


def followed_order(episode: dict, commanded: Sequence[str]) -> bool:
    """An episode record of `moedp.evaluation.loop` succeeded in the commanded order: the task reached
    its goal and its subtasks were first done in that order (`done_steps`)."""
    steps = done_steps(episode)
    return (
        bool(episode["success"])
        and all(steps[name] is not None for name in commanded)
        and completion_order(steps, commanded) == list(commanded)
    )
