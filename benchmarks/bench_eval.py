"""Wall time of an evaluation: N nominal + N disturbed episodes with a tiny untrained policy.

    python benchmarks/bench_eval.py [--task table_cleanup] [--episodes 50] [--workers 2]
        [--max-episode-steps K]

An untrained policy never succeeds, so every episode runs to the horizon: the worst case.
Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the tests' untrained policy


def main(argv: list[str] | None = None) -> int:
    import torch

    from moedp import sim
    from moedp.evaluation.loop import evaluate, format_summary

    from helpers import untrained_policy

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="table_cleanup", choices=sim.TASK_NAMES)
    parser.add_argument("--episodes", type=int, default=50, help="per condition")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--max-episode-steps", type=int, default=None)
    parser.add_argument("--out", default=None, help="also save eval.json + routing.npz here")
    args = parser.parse_args(argv)

    torch.set_num_threads(1)
    policy = untrained_policy(args.task)
    disturbed = "disturbed:" + sim.get_task(args.task).disturbance_objects[0]
    start = time.monotonic()
    result = evaluate(
        policy,
        args.task,
        episodes=args.episodes,
        conditions=["nominal", disturbed],
        workers=args.workers,
        sampler="ddim",
        num_inference_steps=10,
        max_steps=args.max_episode_steps,
    )
    wall = time.monotonic() - start
    print(format_summary(result))
    t = result.timing
    print(
        json.dumps(
            {
                "episodes": len(result.episodes),
                "workers": args.workers,
                "wall_seconds": round(wall, 1),
                "env_steps": t["env_steps"],
                "env_steps_per_second": round(t["env_steps"] / wall, 1),
                "policy_seconds": round(t["policy_seconds"], 1),
                "policy_rounds": t["policy_rounds"],
            }
        )
    )
    if args.out:
        result.save(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
