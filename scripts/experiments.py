"""Resumable CPU-scale experiments: collect demos, train DP and MoE-DP, evaluate.

    python scripts/experiments.py table1 --tasks table_cleanup --seeds 0 [--methods moe_dp dp]
        [--root runs/cpu_lowdim] [--data data] [--demos 100] [--episodes 50] [--conditions both]
        [--eval-every N] [--set key=value ...]

Every stage is skipped when its output exists and resumed when it was interrupted, so the
command can be run again and again, a few runs at a time, on a machine that may stop at any
moment. Per (task, method, seed) the run folder is ROOT/<task>/<method>/seed<k>/ and its final
evaluation ROOT/<task>/<method>/seed<k>/eval/final/eval.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from moedp.cli import main as moedp


def ensure_demos(task: str, data: Path, demos: int, workers: int) -> Path:
    path = data / f"{task}.hdf5"
    if not path.exists():
        assert moedp(["collect", "--task", task, "--episodes", str(demos), "--out", str(path),
                      "--workers", str(workers), "--seed", "0"]) == 0
    return path


def ensure_trained(run: Path, task: str, method: str, seed: int, dataset: Path, sets: list[str]) -> None:
    summary = run / "summary.json"
    if summary.exists() and (s := json.loads(summary.read_text()))["step"] >= s["total_steps"]:
        return
    if (run / "config.json").exists():
        assert moedp(["train", "--resume", str(run)]) == 0
    else:
        args = ["train", "--task", task, "--dataset", str(dataset), "--policy", method, "--preset", "cpu_lowdim",
                "--seed", str(seed), "--out", str(run)]
        assert moedp(args + [a for s in sets for a in ("--set", s)]) == 0


def ensure_evaluated(run: Path, task: str, episodes: int, conditions: list[str], workers: int) -> dict:
    out = run / "eval" / "final"
    if not (out / "eval.json").exists():
        import torch

        from moedp.evaluate import evaluate
        from moedp.policy import DiffusionPolicy

        torch.set_num_threads(1)
        policy = DiffusionPolicy.from_pretrained(run / "checkpoints" / "latest" / "policy")
        evaluate(policy, task, episodes=episodes, conditions=conditions, workers=workers).save(out)
    return json.loads((out / "eval.json").read_text())


def table1(args: argparse.Namespace) -> None:
    # periodic evaluation is costly on 2 cores: by default only the final evaluation is run
    sets = [f"eval.every_epochs={args.eval_every}", *args.set]
    for task in args.tasks:
        dataset = ensure_demos(task, args.data, args.demos, args.workers)
        for seed in args.seeds:
            for method in args.methods:
                run = args.root / task / method / f"seed{seed}"
                ensure_trained(run, task, method, seed, dataset, sets)
                result = ensure_evaluated(run, task, args.episodes, args.conditions.split(","), args.workers)
                rates = {c: round(s["success_rate"], 3) for c, s in result["summary"].items()}
                print(f"{task} {method} seed{seed}: {rates}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="experiment", required=True)
    t1 = sub.add_parser("table1", help="DP vs MoE-DP, nominal and disturbed (the paper's Table 1)")
    t1.add_argument("--tasks", nargs="+", required=True)
    t1.add_argument("--seeds", nargs="+", type=int, default=[0])
    t1.add_argument("--methods", nargs="+", default=["moe_dp", "dp"], choices=["moe_dp", "dp"])
    t1.add_argument("--root", type=Path, default=Path("runs/cpu_lowdim"))
    t1.add_argument("--data", type=Path, default=Path("data"))
    t1.add_argument("--demos", type=int, default=100)
    t1.add_argument("--episodes", type=int, default=50, help="evaluation episodes per condition")
    t1.add_argument("--conditions", default="both",
                    help="nominal | disturbed | both, or a list such as nominal,disturbed:red_cube")
    t1.add_argument("--workers", type=int, default=2)
    t1.add_argument("--eval-every", type=int, default=0, help="periodic evaluation every N epochs (0: final only)")
    t1.add_argument("--set", action="append", default=[], help="extra training overrides")
    args = parser.parse_args()
    {"table1": table1}[args.experiment](args)


if __name__ == "__main__":
    sys.exit(main())
