"""Render each registered task's initial scene (agentview) to docs/tasks/<task>.png.

python scripts/render_task_images.py [--tasks ...] [--size 256] [--seed 0] [--out docs/tasks]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    import imageio.v3 as iio

    from moedp import sim  # sets MUJOCO_GL before mujoco loads

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(sim.TASK_NAMES), choices=sim.TASK_NAMES)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--camera", default="agentview")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "tasks")
    args = parser.parse_args(argv)

    args.out.mkdir(parents=True, exist_ok=True)
    for task in args.tasks:
        env = sim.make_env(task, seed=args.seed)
        try:
            env.reset(seed=args.seed)
            path = args.out / f"{task}.png"
            iio.imwrite(path, env.render(camera=args.camera, size=args.size))
            print(path)
        finally:
            env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
