"""Offline routing of demonstrations: the trained encoder + router over every demo step.

For demo step t the policy sees the To-step window obs[t-To+1 .. t] (steps before the demo's
start repeat its first step, as in training and closed-loop evaluation), and we keep the router
probabilities at the window's last step, as evaluation.loop records them at a policy call. The
router is applied per observation step, so these depend on obs[t] alone today; the window is
built anyway so a history-dependent encoder would still be analysed the way it is run.
Only the encoder and MoE layer run (no denoising), batched under torch.no_grad.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch

from moedp.analysis import AnalysisError
from moedp.analysis.metrics import RoutingRecord
from moedp.data.dataset import load_episodes
from moedp.data.hdf5 import DemoFile
from moedp.run_folder import RunFolder
from moedp.run_folder.loader import load_run_policy

DEFAULT_BATCH_SIZE = 512


@dataclass
class DemoRouting:
    demo_names: list[str]
    bounds: np.ndarray  # (E, 2) rows [start, end) of each demo
    probs: np.ndarray  # (M, N) float32, router probabilities at every demo step
    indices: np.ndarray  # (M, k) experts the router selected (top-k, largest weight first)
    subtask: np.ndarray  # (M,) int64 the demo's subtask label
    subtask_names: list[str]
    task: str | None = None
    checkpoint: str | None = None

    def record(self) -> RoutingRecord:
        return RoutingRecord(self.probs, self.indices[:, 0], self.subtask)

    def episode(self, i: int) -> dict[str, np.ndarray]:
        """Demo i in routing.npz's per-episode form (steps, subtask, probs, indices)."""
        begin, end = self.bounds[i]
        return {
            "steps": np.arange(end - begin),
            "subtask": self.subtask[begin:end],
            "probs": self.probs[begin:end],
            "indices": self.indices[begin:end],
        }


def read_subtask_labels(path: str | os.PathLike, demos: list[str]) -> tuple[list[str], list[np.ndarray]]:
    """(subtask_names, per-demo label arrays), read without loading the observations: moedp's
    `subtask` arrays, or labels derived from MimicGen's datagen_info/subtask_term_signals."""
    with DemoFile(path) as f:
        return f.subtask_names, [f.subtask_labels(demo) for demo in demos]


def route_demos(
    policy,
    dataset: str | os.PathLike,
    key_map: dict | None = None,
    demos: list[str] | None = None,
    batch_size: int = DEFAULT_BATCH_SIZE,
) -> DemoRouting:
    """Router probabilities for every step of the listed demos (all when None) of `dataset`."""

    if policy.moe is None:
        raise AnalysisError("the policy has no MoE layer (config moe is null); there is no router to analyse")
    config = policy.config
    encoder = config.encoder
    episodes = load_episodes(
        dataset,
        lowdim=encoder.lowdim,
        cameras=encoder.cameras,
        image_size=tuple(encoder.image_size),
        action_dim=config.action_dim,
        key_map=key_map,
        demos=demos,
    )
    subtask_names, labels = read_subtask_labels(dataset, episodes.names)
    for name, label, (begin, end) in zip(episodes.names, labels, episodes.bounds):
        if len(label) != end - begin:
            raise AnalysisError(
                f"{dataset}: 'data/{name}/subtask' has {len(label)} steps, actions {end - begin}"
            )

    # window rows of every step: t-To+1 .. t, clipped to the demo's first row
    offsets = np.arange(-config.n_obs_steps + 1, 1)
    starts = np.repeat(episodes.bounds[:, 0], episodes.bounds[:, 1] - episodes.bounds[:, 0])
    steps = np.arange(len(starts))
    window_rows = np.maximum(steps[:, None] + offsets[None, :], starts[:, None])  # (M, To)

    device = next(policy.parameters()).device
    was_training = policy.training
    policy.eval()
    probs, indices = [], []
    try:
        with torch.no_grad():
            for lo in range(0, len(steps), batch_size):
                rows = window_rows[lo : lo + batch_size]
                obs = {k: torch.from_numpy(v[rows]).to(device) for k, v in episodes.obs.items()}
                _, routing = policy.condition(obs)
                probs.append(routing.probs[:, -1].float().cpu().numpy())
                indices.append(routing.indices[:, -1].cpu().numpy())
    finally:
        policy.train(was_training)
    return DemoRouting(
        episodes.names,
        episodes.bounds,
        np.concatenate(probs),
        np.concatenate(indices),
        np.concatenate(labels),
        subtask_names,
    )


def route_run_demos(
    run_dir: str | os.PathLike, checkpoint: str | None = None, batch_size: int = DEFAULT_BATCH_SIZE
) -> DemoRouting:
    """Route the run's demos (those it trained on, validation demos included)
    through its policy (CPU)."""
    policy, checkpoint_name = load_run_policy(run_dir, checkpoint)
    run = RunFolder(run_dir)
    data = run.training_data()
    routing = route_demos(policy, data.dataset, data.key_map, data.demos, batch_size)
    routing.task = run.read_config().get("task")
    routing.checkpoint = checkpoint_name
    return routing
