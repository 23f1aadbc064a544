"""Success of one trained run under other inference settings (no retraining): sampler, number
of denoising steps, and actions executed per prediction (n_action_steps, Ta).

    python scripts/inference_sweep.py --run RUN --variants ddim10_ta8 ddim10_ta4 ddpm100_ta8 \
        [--episodes 20] [--conditions nominal] [--workers 1]

A variant is <sampler><steps>_ta<Ta>. Results go to RUN/inference/<variant>/ (eval.json +
routing.npz), outside RUN/eval/, so `moedp report` does not mix them into the run's success.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import torch

from moedp.evaluation.loop import evaluate
from moedp.policy import DiffusionPolicy
from moedp.run_folder import LATEST, RunFolder


def parse_variant(text: str) -> tuple[str, int, int]:
    match = re.fullmatch(r"(ddim|ddpm)(\d+)_ta(\d+)", text)
    if not match:
        raise SystemExit(f"variant {text!r}: expected <ddim|ddpm><steps>_ta<n_action_steps>, e.g. ddim10_ta8")
    return match.group(1), int(match.group(2)), int(match.group(3))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--variants", nargs="+", required=True)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument(
        "--conditions", default="nominal", help="comma list, e.g. nominal,disturbed:green_cube"
    )
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(1)
    task = RunFolder(args.run).read_config()["task"]
    for text in args.variants:
        sampler, steps, ta = parse_variant(text)
        out = args.run / "inference" / text
        if not (out / "eval.json").exists():
            policy = DiffusionPolicy.from_pretrained(RunFolder(args.run).resolve_checkpoint(LATEST)[1])
            if not 1 <= ta <= policy.config.horizon - policy.config.n_obs_steps + 1:
                raise SystemExit(f"{text}: n_action_steps must be in [1, horizon - n_obs_steps + 1]")
            policy.config.n_action_steps = ta  # inference only: training never saw Ta
            evaluate(
                policy,
                task,
                episodes=args.episodes,
                conditions=args.conditions,
                workers=args.workers,
                sampler=sampler,
                num_inference_steps=steps,
            ).save(out)
        summary = json.loads((out / "eval.json").read_text())["summary"]
        print(text, {c: round(s["success_rate"], 3) for c, s in summary.items()}, flush=True)


if __name__ == "__main__":
    main()
