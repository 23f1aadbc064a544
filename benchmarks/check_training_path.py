"""Seed-for-seed check of the training path: `moedp train` (preset cpu_lowdim, DP and MoE-DP)
for a few hundred steps in this source tree and in another one (e.g. main before a change),
same seed and data, losses logged every step; prints where the curves differ.

    git archive main src | tar -x -C /tmp/old      # the previous code
    python benchmarks/check_training_path.py --old /tmp/old/src [--steps 200] [--methods dp moe_dp]

The data is synthetic (30 demos of 120 steps with the preset's keys, an 18-dim object vector);
what is compared is the arithmetic of the step, not what it learns. Exit status 1 when a curve
is neither bitwise equal nor within --rtol.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE_SRC = Path(__file__).resolve().parents[1] / "src"


def write_demos(path: Path, demos: int = 30, steps: int = 120, object_dim: int = 18) -> None:
    sys.path.insert(0, str(HERE_SRC))
    from moedp.data.hdf5 import write_dataset

    rng = np.random.default_rng(0)
    out = []
    for _ in range(demos):
        t = np.linspace(0, 1, steps)[:, None]
        obs = {
            "robot0_eef_pos": np.sin(t * rng.uniform(1, 4, 3)),
            "robot0_eef_quat": np.cos(t * rng.uniform(1, 4, 4)),
            "robot0_gripper_qpos": rng.uniform(-0.04, 0.04, (steps, 2)),
            "object": np.sin(t * rng.uniform(1, 6, object_dim)) + rng.normal(0, 0.01, (steps, object_dim)),
        }
        actions = np.tanh(
            np.concatenate(
                [
                    np.gradient(obs["robot0_eef_pos"], axis=0) * 50,
                    rng.normal(0, 0.1, (steps, 3)),
                    np.sign(np.sin(6 * t)),
                ],
                axis=1,
            )
        )
        out.append(
            {
                "obs": obs,
                "actions": actions,
                "rewards": np.zeros(steps),
                "dones": (t[:, 0] == 1).astype(int),
                "states": np.zeros((steps, 4)),
                "subtask": (t[:, 0] > 0.5).astype(int),
            }
        )
    write_dataset(
        path, out, env_args={"env_name": "synthetic", "type": 1, "env_kwargs": {}}, subtask_names=["a", "b"]
    )


def losses(src: Path, dataset: Path, method: str, steps: int, out: Path) -> list[dict]:
    env = {**os.environ, "PYTHONPATH": str(src)}
    cmd = [
        sys.executable,
        "-m",
        "moedp",
        "train",
        "--dataset",
        str(dataset),
        "--policy",
        method,
        "--preset",
        "cpu_lowdim",
        # --max-steps: the old spelling of --max-train-steps, which trees from before the rename also accept
        "--out",
        str(out),
        "--max-steps",
        str(steps),
        "--set",
        "log.every_steps=1",
        "--set",
        "log.tensorboard=false",
        "--set",
        f"log.checkpoint_every_steps={steps}",
    ]
    done = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if done.returncode:
        tail = done.stderr.strip().splitlines()[-1:] or ["no message"]
        raise SystemExit(f"moedp train ({method}, {src}) failed: {tail[0]}")
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    return [r for r in rows if "train/loss" in r]


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--old", type=Path, required=True, help="the other source tree's src/ folder")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--methods", nargs="+", default=["dp", "moe_dp"])
    parser.add_argument("--rtol", type=float, default=1e-4, help="relative tolerance on each step's loss")
    args = parser.parse_args()
    if not (args.old / "moedp" / "cli.py").is_file():
        raise SystemExit(f"--old {args.old}: not a source tree (no moedp/cli.py under it)")
    failed = False
    with tempfile.TemporaryDirectory() as tmp:
        dataset = Path(tmp) / "demos.hdf5"
        write_demos(dataset)
        for method in args.methods:
            new = losses(HERE_SRC, dataset, method, args.steps, Path(tmp) / f"new_{method}")
            old = losses(args.old, dataset, method, args.steps, Path(tmp) / f"old_{method}")
            keys = [
                k for k in new[0] if k.startswith("train/") and k not in ("train/samples_per_s", "train/lr")
            ]
            worst = {k: max(abs(a[k] - b[k]) / max(abs(b[k]), 1e-12) for a, b in zip(new, old)) for k in keys}
            bitwise = all(a[k] == b[k] for a, b in zip(new, old) for k in keys)
            first_diff = next((a["step"] for a, b in zip(new, old) if any(a[k] != b[k] for k in keys)), None)
            ok = len(new) == len(old) == args.steps and (bitwise or max(worst.values()) <= args.rtol)
            failed |= not ok
            print(
                f"{method:7s} {len(new)} steps: {'bitwise equal' if bitwise else 'not bitwise equal'}"
                f"{'' if first_diff is None else f' (first difference at step {first_diff})'}; "
                f"largest relative difference per logged loss: "
                + ", ".join(f"{k[6:]} {v:.2e}" for k, v in worst.items())
                + (
                    f"; final loss new {new[-1]['train/loss']:.6f} old {old[-1]['train/loss']:.6f} "
                    f"-> {'OK' if ok else 'DIFFERENT'}"
                ),
                flush=True,
            )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
