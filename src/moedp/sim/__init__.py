"""Simulation suite: long-horizon robosuite tasks, disturbances and scripted experts.

Public surface (see docs/sim-contract.md)::

    from moedp import sim
    sim.TASK_NAMES, sim.get_task(name), sim.make_env(name, observations=..., disturbance=..., seed=...)
"""

from __future__ import annotations

import logging
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the mujoco import


def _drop_robosuite_import_noise(record: logging.LogRecord) -> bool:
    # robosuite warns at import about optional extras (private macros, robosuite_models,
    # mink) that this project does not use.
    msg = record.getMessage()
    return not any(
        s in msg
        for s in (
            "macro file",
            "setup_macros",
            "robosuite_models",
            "mink",
            "Loading controller configuration",
        )
    )


logging.getLogger("robosuite_logs").addFilter(_drop_robosuite_import_noise)

from moedp.sim.env import TaskEnv  # noqa: E402
from moedp.sim.registry import get_task, task_names  # noqa: E402

TASK_NAMES: tuple[str, ...] = task_names()


def make_env(
    task: str,
    observations: str = "lowdim",
    disturbance: str | None = None,
    seed: int | None = None,
    **options,
) -> TaskEnv:
    """Build the gymnasium env of a registered task.

    ``options``: ``disturbance_delay`` (steps, default 5), ``image_size`` (default 84),
    ``controller`` (robosuite composite controller config; default BASIC / OSC_POSE),
    ``task_failure`` (default True; False: the task's own failure, e.g. a wrong order, does not
    end the episode).
    ``make_env(**env.env_args)`` rebuilds an equivalent env.
    """
    return TaskEnv(get_task(task), observations=observations, disturbance=disturbance, seed=seed, **options)


__all__ = ["TASK_NAMES", "TaskEnv", "get_task", "make_env", "task_names"]
