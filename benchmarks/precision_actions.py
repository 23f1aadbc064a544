"""How far bf16 sampling moves a trained policy's actions from float32's: the same weights, the
same observation windows (from the run's own validation-or-training demos) and the same initial
noise, sampled once in each precision. Prints the largest and mean absolute difference, in the
action's own units and relative to each action dimension's range in the data.

    python benchmarks/precision_actions.py results/cpu_lowdim/pick_two_cubes/moe_dp/seed0 \\
        results/cpu_lowdim/pick_two_cubes/dp/seed0 [--windows 512] [--batch 64] \\
        [--dataset data/pick_two_cubes.hdf5]

--dataset: the run's demo file where it is now (committed runs store the path they trained from).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from moedp.data.dataset import SequenceDataset, load_episodes
from moedp.policy import DiffusionPolicy
from moedp.run_folder import RunFolder


def compare(run: Path, windows: int, batch: int, dataset: Path | None) -> dict:
    folder = RunFolder(run)
    _, path = folder.resolve_checkpoint()
    policy = DiffusionPolicy.from_pretrained(path).eval()
    config = policy.config
    if dataset is None:
        data = folder.training_data()
        dataset, key_map, demos = data.dataset, data.key_map, data.demos
    else:
        key_map, demos = folder.read_config()["data"].get("key_map") or {}, None
    episodes = load_episodes(
        dataset,
        config.encoder.lowdim,
        config.encoder.cameras,
        config.encoder.image_size,
        config.action_dim,
        key_map,
        demos,
    )
    dataset = SequenceDataset(episodes, config.horizon, config.n_obs_steps, config.n_action_steps)
    picks = np.random.default_rng(0).choice(len(dataset), size=min(windows, len(dataset)), replace=False)
    span = episodes.actions.max(0) - episodes.actions.min(0)
    differences = []
    for first in range(0, len(picks), batch):
        sample = dataset.__getitems__(picks[first : first + batch])
        obs = {k: v.float() if v.is_floating_point() else v for k, v in sample["obs"].items()}
        noise = torch.randn(
            (len(sample["action"]), config.horizon, config.action_dim),
            generator=torch.Generator().manual_seed(first),
        )
        actions = {}
        for precision in ("fp32", "bf16"):
            policy.set_precision(precision)
            with torch.no_grad():
                actions[precision] = policy.predict_action(obs, noise=noise).action.double().numpy()
        differences.append(np.abs(actions["bf16"] - actions["fp32"]))
    diff = np.concatenate(differences)  # (windows, Ta, Da)
    return {
        "run": str(run),
        "windows": len(picks),
        "max": float(diff.max()),
        "mean": float(diff.mean()),
        "max_of_range": float((diff / np.maximum(span, 1e-9)).max()),
        "mean_of_range": float((diff / np.maximum(span, 1e-9)).mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--windows", type=int, default=512)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument(
        "--dataset", type=Path, help="the demo file, where the runs' config.json no longer points"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("| run | windows | largest difference | mean | largest / the dimension's range | mean / range |")
    print("| --- | --- | --- | --- | --- | --- |")
    for run in args.runs:
        r = compare(run, args.windows, args.batch, args.dataset)
        print(
            f"| {r['run']} | {r['windows']} | {r['max']:.4f} | {r['mean']:.5f} | {r['max_of_range']:.2%} | "
            f"{r['mean_of_range']:.3%} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
