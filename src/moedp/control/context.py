"""What the forced experts see (`moedp control --context demo`): a commanded subtask's demo context.

Commanding a subtask out of the demonstrated order runs its experts on a scene no demo step of
that subtask shows: on pick_two_cubes, red before green puts the pick_red_cube experts in front
of a green cube still on the table, where every pick_red_cube demo step has it in the container
(docs/control.md, "Why the new order fails"). With `--context demo` the policy is shown, for
each object whose own subtasks are in another state than the demos had them at the commanded
subtask (done there and not here, or the reverse), that object as it was in the demo step of the
commanded subtask nearest to the rest of the scene. Everything else is the real observation; an
object's offset from the gripper is recomputed from the real gripper position.

Which subtasks are an object's: those whose name ends in "_<object>" (the rule of `--order`). In
the demos a subtask at task position p sees subtasks 0..p-1 done and the rest not done (the
demonstrated order is the task's). Objects without subtasks (a container, a target mat) and the
commanded subtask's own object are never replaced unless their state disagrees with the demos.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from moedp.control.order import ControlError, object_subtasks

OBJECT_KEY = "object"
EEF_KEY = "robot0_eef_pos"


@dataclass(frozen=True)
class ObjectColumns:
    """Where one object lives in obs["object"]: all its columns, and (movables only) its
    position and its offset from the gripper (position - gripper, world frame)."""

    name: str
    columns: np.ndarray
    pos: slice | None = None
    to_eef: slice | None = None


def object_columns(
    layout: Sequence[tuple[str, int]], movables: Sequence[str], fixtures: Sequence[str]
) -> list[ObjectColumns]:
    """Group an env's `object_layout` ([(label, size)]) by object: a movable's "<m>_pos",
    "<m>_quat", "<m>_to_robot0_eef_pos"; a fixture's joints ("<fixture>_<joint>")."""
    spans, start = {}, 0
    for label, size in layout:
        spans[label] = slice(start, start + size)
        start += size
    labels = {m: (f"{m}_pos", f"{m}_quat", f"{m}_to_robot0_eef_pos") for m in movables}
    objects = [
        ObjectColumns(
            m, np.r_[tuple(spans[label] for label in labels[m])], spans[labels[m][0]], spans[labels[m][2]]
        )
        for m in movables
    ]
    claimed = {label for triple in labels.values() for label in triple}
    for fixture in fixtures:
        joints = [label for label in spans if label not in claimed and label.startswith(fixture + "_")]
        if joints:
            objects.append(ObjectColumns(fixture, np.concatenate([np.r_[spans[j]] for j in joints])))
    return objects


@dataclass(frozen=True)
class ContextChoice:
    """While `subtask` is commanded, `objects` are shown as in demo step `demo_step` (a row of
    the context's demo arrays)."""

    subtask: int
    objects: tuple[str, ...]
    demo_step: int


class DemoContext:
    """`view(obs, subtask, subtasks_done)`: the observation shown to the policy while `subtask`
    (0-based, task order) is commanded (`choose` then `apply`). Built from the demos the run
    trained on: their raw low-dim observations and subtask labels, matched in the policy's
    normalised units."""

    def __init__(
        self,
        policy,
        objects: list[ObjectColumns],
        subtask_names: Sequence[str],
        demo_obs: dict[str, np.ndarray],
        labels: np.ndarray,
    ):
        lowdim = dict(policy.config.encoder.lowdim)
        if OBJECT_KEY not in lowdim or EEF_KEY not in lowdim:
            raise ControlError(
                f"--context demo needs the policy to read {OBJECT_KEY!r} and {EEF_KEY!r} "
                f"(policy.encoder.lowdim has {', '.join(lowdim)})"
            )
        self.policy, self.keys = policy, list(lowdim)
        self.objects, self.subtask_names = objects, list(subtask_names)
        self.owned = {o.name: object_subtasks(o.name, self.subtask_names) for o in objects}
        self.demo_obs = {k: np.asarray(demo_obs[k], dtype=np.float64) for k in self.keys}
        self.features = self._normalised(self.demo_obs)  # (M, D) flat, as the encoder concatenates
        self.rows = [np.flatnonzero(labels == s) for s in range(len(self.subtask_names))]
        offset, self.object_offset = 0, None
        for key in self.keys:
            if key == OBJECT_KEY:
                self.object_offset = offset
            offset += lowdim[key]

    @classmethod
    def from_run(cls, policy, task: str, run_dir) -> "DemoContext":
        """The context of the demos `run_dir` trained on (its dataset, key map and demo split)."""
        from moedp import sim
        from moedp.analysis.demos import read_subtask_labels
        from moedp.data.dataset import load_episodes
        from moedp.run_folder import RunFolder

        env = sim.make_env(task)
        try:
            objects = object_columns(
                env.object_layout, env.world.movable_names, [f.name for f in env.task.fixtures()]
            )
            subtask_names = [s.name for s in env.task.subtasks]
        finally:
            env.close()
        data = RunFolder(run_dir).training_data()
        path, encoder = data.dataset, policy.config.encoder
        episodes = load_episodes(
            path,
            lowdim=encoder.lowdim,
            action_dim=policy.config.action_dim,
            key_map=data.key_map,
            demos=data.demos,
        )
        names, labels = read_subtask_labels(path, episodes.names)
        if list(names) != subtask_names:
            raise ControlError(f"{path}: subtasks {names} are not task {task!r}'s {subtask_names}")
        return cls(policy, objects, subtask_names, episodes.obs, np.concatenate(labels))

    def replaced(self, subtask: int, subtasks_done: Sequence[bool]) -> list[ObjectColumns]:
        """The objects whose subtasks' state differs from the demos' at `subtask`."""
        return [
            o
            for o in self.objects
            if any(bool(subtasks_done[j]) != (j < subtask) for j in self.owned[o.name])
        ]

    def choose(self, obs: dict, subtask: int, subtasks_done: Sequence[bool]) -> "ContextChoice | None":
        """Which objects to replace while `subtask` is commanded, and the demo step to take them
        from: the step of that subtask nearest to `obs` on every other column (None: nothing to
        replace). A controller chooses once per command, so the shown objects stay put."""
        replaced = self.replaced(subtask, subtasks_done)
        rows = self.rows[subtask]
        if not replaced or len(rows) == 0:
            return None
        columns = np.concatenate([o.columns for o in replaced])
        keep = np.ones(self.features.shape[1], dtype=bool)
        keep[self.object_offset + columns] = False
        query = self._normalised({k: np.asarray(obs[k], dtype=np.float64)[None] for k in self.keys})[0]
        gaps = self.features[rows][:, keep] - query[keep]
        nearest = int(rows[int(np.argmin(np.einsum("ij,ij->i", gaps, gaps)))])
        return ContextChoice(subtask, tuple(o.name for o in replaced), nearest)

    def apply(self, obs: dict, choice: "ContextChoice | None") -> dict:
        """`obs` with the chosen objects as in the chosen demo step (their offsets from the gripper
        recomputed from the real gripper position)."""
        if choice is None:
            return obs
        shown = np.array(obs[OBJECT_KEY], dtype=np.float64, copy=True)
        demo_object = self.demo_obs[OBJECT_KEY][choice.demo_step]
        eef = np.asarray(obs[EEF_KEY], dtype=np.float64)
        for o in self.objects:
            if o.name in choice.objects:
                shown[o.columns] = demo_object[o.columns]
                if o.pos is not None:
                    shown[o.to_eef] = shown[o.pos] - eef
        return {**obs, OBJECT_KEY: shown.astype(np.asarray(obs[OBJECT_KEY]).dtype, copy=False)}

    def view(self, obs: dict, subtask: int, subtasks_done: Sequence[bool]) -> dict:
        """choose + apply on one observation."""
        return self.apply(obs, self.choose(obs, subtask, subtasks_done))

    def _normalised(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        normalizer = self.policy.normalizer
        with torch.no_grad():
            parts = [
                normalizer.normalize(k, torch.as_tensor(obs[k], dtype=torch.float32)).numpy()
                for k in self.keys
            ]
        return np.concatenate(parts, axis=1).astype(np.float64)
