"""Synchronous against asynchronous serving on a simulated robot in real time: a robosuite env
stepped at its control frequency (20 Hz) by a client of `moedp serve` (its own process, over
loopback), the server adding a fixed latency to every prediction (--simulate-latency-ms).

Per run, latency and mode (sync; async: --prefetch Q) it prints and writes: success over the
same evaluation episodes (the reset seeds of `moedp eval --seed 0`), the control loop's
frequency (steps per second of wall time: 20 when the robot never waits), the share of steps
that waited for a prediction and the time waited per chunk. A synchronous robot waits a whole
prediction every n_action_steps steps; an asynchronous one only when a prediction takes longer
than Q control periods, and executes actions planned from observations up to Q steps old.

    python benchmarks/bench_async.py --runs results/cpu_lowdim/pick_two_cubes/dp/seed0 \\
        results/cpu_lowdim/pick_two_cubes/moe_dp/seed0 [--latency-ms 0 100 300] [--episodes 10] \\
        [--prefetch 6] [--blend replace] [--condition nominal] [--out FILE.jsonl]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from moedp import sim
from moedp.evaluation.loop import disturbance_of, eval_seed
from moedp.run_folder import RunFolder
from moedp.serve.client import PolicyClient
from moedp.sim.env import CONTROL_FREQ
from moedp.sim.registry import get_task


def start_server(run: Path, latency_ms: float, prefetch: int, blend: str) -> tuple[subprocess.Popen, str]:
    """`moedp serve` on a free port, one torch thread; (process, url) once it listens."""
    argv = [
        sys.executable,
        "-m",
        "moedp",
        "serve",
        "--run",
        str(run),
        "--port",
        "0",
        "--simulate-latency-ms",
        str(latency_ms),
    ]
    if prefetch:
        argv += ["--prefetch", str(prefetch), "--blend", blend]
    process = subprocess.Popen(
        argv,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    lines = []
    for line in process.stdout:
        lines.append(line)
        if line.startswith("listening on "):
            return process, line.split()[2].rstrip(";")
    raise RuntimeError(f"moedp serve did not start:\n{''.join(lines)}")


def episode(client: PolicyClient, env, keys: list[str], seed: int, max_steps: int) -> dict:
    """One episode in real time: a step every 1 / CONTROL_FREQ s unless the last one ran over."""
    period = 1.0 / CONTROL_FREQ
    obs, info = env.reset(seed=seed)
    client.reset(seed=seed)
    waited_ms, chunks, waits, steps, success = 0.0, 0, 0, 0, False
    started = time.perf_counter()
    deadline = started
    while steps < max_steps:
        result = client.step({k: obs[k] for k in keys})
        obs, _, terminated, truncated, info = env.step(result.action)
        steps += 1
        chunks += result.predicted
        waits += result.waited_ms > 0
        waited_ms += result.waited_ms
        success = bool(info["success"])
        if success or terminated or truncated:
            break
        deadline += period
        pause = deadline - time.perf_counter()
        if pause > 0:
            time.sleep(pause)
        else:
            deadline = time.perf_counter()  # running late: the next period starts now
    wall = time.perf_counter() - started
    return {
        "seed": seed,
        "success": success,
        "steps": steps,
        "wall_s": wall,
        "hz": steps / wall,
        "chunks": chunks,
        "waiting_steps": waits,
        "waited_ms": waited_ms,
    }


def measure(run: Path, latency_ms: float, prefetch: int, blend: str, episodes: int, condition: str) -> dict:
    config = RunFolder(run).read_config()
    task = config["task"]
    keys = [*config["policy"]["encoder"]["lowdim"], *config["policy"]["encoder"]["cameras"]]
    observations = "image" if config["policy"]["encoder"]["cameras"] else "lowdim"
    env = sim.make_env(task, observations=observations, disturbance=disturbance_of(task, condition), seed=0)
    max_steps = get_task(task).horizon
    process, url = start_server(run, latency_ms, prefetch, blend)
    try:
        with PolicyClient(url) as client:
            records = [episode(client, env, keys, eval_seed(0, k), max_steps) for k in range(episodes)]
    finally:
        process.terminate()
        process.wait(10)
        env.close()
    chunks = sum(r["chunks"] for r in records)
    return {
        "run": str(run),
        "task": task,
        "method": config["method"],
        "condition": condition,
        "latency_ms": latency_ms,
        "mode": f"async (prefetch {prefetch}, {blend})" if prefetch else "sync",
        "episodes": episodes,
        "success_rate": float(np.mean([r["success"] for r in records])),
        "control_hz": float(np.sum([r["steps"] for r in records]) / np.sum([r["wall_s"] for r in records])),
        "waiting_step_share": float(
            sum(r["waiting_steps"] for r in records) / sum(r["steps"] for r in records)
        ),
        "waited_ms_per_chunk": float(sum(r["waited_ms"] for r in records) / max(chunks, 1)),
        "mean_steps": float(np.mean([r["steps"] for r in records])),
        "load_average": os.getloadavg()[0],
        "episodes_detail": records,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path, nargs="+", required=True, help="run folders with weights")
    parser.add_argument("--latency-ms", type=float, nargs="+", default=[0.0, 100.0, 300.0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--prefetch", type=int, default=6, help="the asynchronous mode's --prefetch")
    parser.add_argument("--blend", default="replace", choices=("replace", "crossfade"))
    parser.add_argument("--modes", nargs="+", default=["sync", "async"], choices=("sync", "async"))
    parser.add_argument("--condition", default="nominal", help="nominal or disturbed:OBJECT")
    parser.add_argument("--out", type=Path, help="append one JSON line per measurement")
    args = parser.parse_args()
    columns = [
        "method",
        "latency, ms",
        "mode",
        "success",
        "control loop, Hz",
        "steps that waited",
        "waited per chunk, ms",
    ]
    print("| " + " | ".join(columns) + " |")
    print("|" + " --- |" * len(columns), flush=True)
    for run in args.runs:
        for latency in args.latency_ms:
            for mode in args.modes:
                row = measure(
                    run,
                    latency,
                    args.prefetch if mode == "async" else 0,
                    args.blend,
                    args.episodes,
                    args.condition,
                )
                successes = round(row["success_rate"] * row["episodes"])
                cells = [
                    row["method"],
                    f"{latency:g}",
                    row["mode"],
                    f"{successes} / {row['episodes']}",
                    f"{row['control_hz']:.1f}",
                    f"{row['waiting_step_share']:.1%}",
                    f"{row['waited_ms_per_chunk']:.0f}",
                ]
                print("| " + " | ".join(cells) + " |", flush=True)
                if args.out is not None:
                    with args.out.open("a") as out:
                        out.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
