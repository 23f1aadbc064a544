"""Env steps/s per task, without cameras and with both 84x84 cameras, beside a bare
robosuite Lift in the same process (one core). Prints figures; asserts nothing.

    python benchmarks/bench_sim.py [--tasks ...] [--steps 300]

Actions are small uniform random deltas (same sequence for every env) so the arm moves
and contacts happen, without flying off to the joint limits.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def steps_per_second(env_step, reset, actions) -> float:
    reset()
    start = time.perf_counter()
    for i, action in enumerate(actions):
        env_step(action)
        if i == len(actions) // 2 - 1:
            reset()  # include a reset's cost, as rollouts do
    return len(actions) / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    import robosuite

    from moedp import sim  # sets MUJOCO_GL before robosuite/mujoco load

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(sim.TASK_NAMES), choices=sim.TASK_NAMES)
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args(argv)
    actions = np.random.default_rng(0).uniform(-0.3, 0.3, size=(args.steps, 7))

    lift = robosuite.make(
        "Lift",
        robots="Panda",
        controller_configs=sim.env.default_controller(),
        use_camera_obs=False,
        has_renderer=False,
        has_offscreen_renderer=False,
        control_freq=20,
        ignore_done=True,
    )
    lift_sps = steps_per_second(lift.step, lift.reset, actions)
    lift.close()
    width = max(len("robosuite Lift (no cameras)"), *(len(f"{t} (2 cams 84x84)") for t in args.tasks))
    print(f"{'env':<{width}} {'steps/s':>8} {'vs Lift':>8}")
    print(f"{'robosuite Lift (no cameras)':<{width}} {lift_sps:>8.1f} {'100%':>8}")
    for task in args.tasks:
        for mode in ("lowdim", "image"):
            env = sim.make_env(task, observations=mode, seed=0)
            sps = steps_per_second(
                env.step,
                lambda: env.reset(seed=0),
                actions if mode == "lowdim" else actions[: args.steps // 3],
            )
            env.close()
            label = f"{task} ({'no cameras' if mode == 'lowdim' else '2 cams 84x84'})"
            print(f"{label:<{width}} {sps:>8.1f} {sps / lift_sps:>8.0%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
