"""Scripted-expert success per task, nominal and with each disturbance object.

    python benchmarks/expert_success.py [--tasks table_cleanup ...] [--episodes 50] [--workers 2]
                                        [--conditions nominal mug ...]

Prints one row per (task, condition): success rate, mean episode length (control steps)
and how often the disturbance fired. Episode i uses env seed i and expert seed i.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time

from tqdm import tqdm


def run_episodes(job: tuple[str, str | None, list[int]]) -> list[tuple[bool, int, bool, int]]:
    from moedp import sim

    task, disturbance, seeds = job
    env = sim.make_env(task, disturbance=disturbance)
    results = []
    try:
        for seed in seeds:
            obs, info = env.reset(seed=seed)
            expert = env.make_expert(seed)
            while True:
                obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
                if terminated or truncated:
                    break
            results.append((bool(info["success"]), env.step_count, bool(info["disturbance"]["fired"]), seed))
    finally:
        env.close()
    return results


def _row(task: str, dist: str | None, res: list[tuple[bool, int, bool, int]]) -> str:
    n = len(res)
    success = sum(r[0] for r in res) / n
    mean_len = sum(r[1] for r in res) / n
    fired = "-" if dist is None else f"{sum(r[2] for r in res) / n:.0%}"
    cond = "nominal" if dist is None else f"disturb {dist}"
    return f"{task:<26} {cond:<22} {success:>8.0%} {mean_len:>9.1f} {fired:>6}"


def main(argv: list[str] | None = None) -> int:
    from moedp import sim

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(sim.TASK_NAMES), choices=sim.TASK_NAMES)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--chunk", type=int, default=5, help="episodes per job")
    parser.add_argument(
        "--conditions",
        nargs="+",
        metavar="NAME",
        help="only these: 'nominal' and/or disturbance objects (default: all of each task)",
    )
    args = parser.parse_args(argv)

    conditions = [(t, d) for t in args.tasks for d in (None, *sim.get_task(t).disturbance_objects)]
    if args.conditions:
        known = {d or "nominal" for _, d in conditions}
        unknown = sorted(set(args.conditions) - known)
        if unknown:
            parser.error(
                f"--conditions: {unknown} match no condition of {args.tasks}; choose from {sorted(known)}"
            )
        conditions = [(t, d) for t, d in conditions if (d or "nominal") in args.conditions]
    jobs, owner = [], []
    for cond in conditions:
        for start in range(0, args.episodes, args.chunk):
            jobs.append((*cond, list(range(start, min(start + args.chunk, args.episodes)))))
            owner.append(cond)
    start = time.time()
    results: dict = {cond: [] for cond in conditions}
    # a row is printed as soon as its condition is done (imap keeps job order), so a run stopped
    # early still leaves the finished rows
    print(f"{'task':<26} {'condition':<22} {'success':>8} {'mean len':>9} {'fired':>6}", flush=True)
    with mp.get_context("spawn").Pool(args.workers) as pool:
        bar = tqdm(total=len(conditions) * args.episodes, desc="expert episodes", unit="ep", file=sys.stderr)
        for cond, res in zip(owner, pool.imap(run_episodes, jobs)):
            results[cond].extend(res)
            bar.update(len(res))
            if len(results[cond]) == args.episodes:
                bar.write(_row(*cond, results[cond]))
                sys.stdout.flush()
        bar.close()
    failures = {cond: [r[3] for r in res if not r[0]] for cond, res in results.items()}
    for (task, dist), seeds in failures.items():
        if seeds:
            print(f"failed seeds, {task} {dist or 'nominal'}: {seeds}")
    print(f"({args.episodes} episodes per row, {time.time() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
