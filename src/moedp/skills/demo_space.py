"""Where an observation lies among the demos, for diagnosis: the policy's normalised low-dim
input, the gripper-to-object offsets in obs["object"], and nearest-neighbour distances to the
demo steps of each subtask. `scripts/diagnose_control.py` (a commanded order) and
`scripts/diagnose_disturbance.py` (after the disturbance) read scenes by these."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from moedp import sim
from moedp.control.context import ObjectColumns, object_columns
from moedp.data.hdf5 import DemoFile

OBJECT_KEY = "object"


# --- geometry of the observation -------------------------------------------------------------
def object_slots(task: str) -> tuple[dict[str, ObjectColumns], list[str]]:
    """{movable: its columns of obs["object"] (`moedp.control.context.object_columns`)} and the
    movables in layout order."""
    env = sim.make_env(task)
    try:
        movables = list(env.world.movable_names)
        objects = object_columns(env.object_layout, movables, [])
    finally:
        env.close()
    return {o.name: o for o in objects}, movables


def subtask_object(name: str, movables: list[str]) -> str | None:
    """The movable a subtask is about: the one named earliest in its name (None: no movable)."""
    named = [(name.find(m), m) for m in movables if m in name]
    return min(named)[1] if named else None


def to_eef(obs_object: np.ndarray, obj: str | None, slots: dict[str, ObjectColumns]) -> float:
    """|object - gripper| from obs["object"] (NaN for no object)."""
    if obj is None:
        return float("nan")
    return float(np.linalg.norm(obs_object[slots[obj].to_eef]))


# --- nearest neighbours in the policy's normalised space -------------------------------------
def normalise(policy, key: str, x: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return policy.normalizer.normalize(key, torch.as_tensor(x, dtype=torch.float32)).numpy()


def flat_input(policy, obs: dict[str, np.ndarray]) -> np.ndarray:
    """The low-dim input as the encoder concatenates it, normalised (rows: steps)."""
    return np.concatenate(
        [normalise(policy, k, np.atleast_2d(obs[k])) for k in policy.config.encoder.lowdim], axis=1
    )


def demo_steps(
    policy, path: str | Path, num_subtasks: int
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Every demo step: its normalised low-dim input, the subtask label of each row, and the
    row indices labelled with each subtask."""
    keys = list(policy.config.encoder.lowdim)
    rows, labels = [], []
    with DemoFile(path) as f:
        for demo in f.demos:
            data = f.read_demo(demo, keys)
            rows.append(flat_input(policy, data["obs"]))
            labels.append(f.subtask_labels(demo))
    features, label = np.concatenate(rows), np.concatenate(labels)
    return features, label, [np.flatnonzero(label == s) for s in range(num_subtasks)]


def object_feature_columns(policy) -> slice:
    """Where obs["object"] lies in the policy's flat low-dim input (ValueError: it reads none)."""
    start = 0
    for key, dim in policy.config.encoder.lowdim.items():
        if key == OBJECT_KEY:
            return slice(start, start + dim)
        start += dim
    raise ValueError(f"the policy reads no {OBJECT_KEY!r} key; nothing to compare the scene by")


def nearest(queries: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Euclidean distance of each query row to its nearest reference row (chunked)."""
    if len(reference) == 0:
        return np.full(len(queries), np.nan)
    ref_sq = (reference**2).sum(1)
    out = np.empty(len(queries))
    for i in range(0, len(queries), 256):
        q = queries[i : i + 256]
        d2 = (q**2).sum(1)[:, None] + ref_sq[None, :] - 2.0 * q @ reference.T
        out[i : i + 256] = np.sqrt(np.clip(d2.min(1), 0.0, None))
    return out
