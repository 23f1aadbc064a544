"""Subtask patterns shared by several tasks."""

from __future__ import annotations

import numpy as np

from moedp.sim.task import Subtask

LIFT_HEIGHT = 0.03  # m above the table top + resting height that counts as "picked"


def container_subtasks(obj: str, container: str, extents: np.ndarray) -> list[Subtask]:
    """``pick_<obj>`` then ``place_<obj>`` (into ``container``).

    The pick latches once the object is held and lifted, and is lost when the object
    lies on the table again outside the container (dropped, or put back by the
    disturbance), so the info shows that the pick must be redone.
    """
    in_container = lambda w: w.inside(obj, container, extents)  # noqa: E731

    def resting_height(w):
        return w.table_top + w.rest_height(obj)

    def picked(w):
        return in_container(w) or (w.is_grasped(obj) and w.pos(obj)[2] > resting_height(w) + LIFT_HEIGHT)

    def back_on_table(w):
        return not in_container(w) and not w.is_grasped(obj) and w.pos(obj)[2] < resting_height(w) + 0.01

    return [
        Subtask(f"pick_{obj}", achieved=picked, lost=back_on_table),
        Subtask(f"place_{obj}", achieved=lambda w: in_container(w) and not w.is_grasped(obj)),
    ]
