"""The files an evaluation writes and analysis, control and report read: one definition.

OUT/eval.json: {"format", "task", "subtask_names", "conditions", "settings", "summary", "timing",
"routing_file", "episodes": [one record per episode, below]}

Per-episode record (`EvalResult.episodes[i]`, also in eval.json under "episodes"):
    index              position in the list, the `ep{index}_` prefix in routing.npz
    condition, episode condition name and episode number within it (0-based)
    seed               the env reset seed
    success            bool
    steps              env steps executed
    subtasks_completed number of subtasks done at the end; subtasks_done: their names
    final_subtask_index info["subtask_index"] at the end (== number of subtasks when all done)
    disturbance_fired, disturbance_step   from info["disturbance"] (False / None for nominal)
    recovered          the disturbance fired and the policy then completed the subtask it interrupted
                       (`Task.placing_subtask`: the hammer back in the drawer, the cube placed again);
                       None when nothing fired
    subtask_done_steps {subtask name: env step at which it was first done, or None}: the order in
                       which subtasks were done (`moedp control` judges a commanded order by it)
    failure            None on success, else "timeout" (horizon or max_episode_steps reached), "task
                       failed" (the task's own failure, e.g. wrong order), "non-finite action",
                       "simulation unstable: ...", "reset failed: ...", "worker crashed: ..."
    policy_calls       number of policy calls in the episode
    video              path of the episode's mp4, or None
    seconds            wall time of the episode
    routing            (in memory only; saved to routing.npz) the arrays below, without the prefix

OUT/routing.npz, for each episode i (C = policy calls of the episode, N = experts, k = experts used):
    ep{i}_steps        (C,) int64    env step at which the call was made (0, Ta, 2 Ta, ...)
    ep{i}_subtask      (C,) int64    info["subtask_index"] the simulator reported at that call
    and for MoE policies only (a DP policy has no router, so these are absent):
    ep{i}_probs        (C, N) float32  router probabilities at the last observation step (the
                                       router's opinion, also when overridden)
    ep{i}_indices      (C, k) int64    experts actually run at the last observation step; k is the
                                       largest count in the episode, shorter rows padded with -1
    ep{i}_weights      (C, k) float32  their combine weights (0 where padded)
    ep{i}_overridden   (C,) bool       a controller override replaced the router's choice
eval.json "subtask_names" names the subtask indices.
"""

from __future__ import annotations

import numpy as np

EVAL_FILE = "eval.json"
ROUTING_FILE = "routing.npz"
CALL_KEYS = ("steps", "subtask")  # every policy
ROUTED_KEYS = (*CALL_KEYS, "probs", "indices", "weights", "overridden")  # MoE policies


def recovered(task, disturbance: dict, done_steps: dict[str, int | None]) -> bool | None:
    """Did the policy complete the subtask the disturbance interrupted, after it fired? None when
    it did not fire (nominal, or the object was never lifted)."""
    if not disturbance.get("fired"):
        return None
    done_at = done_steps.get(task.placing_subtask(disturbance["object"]))
    return done_at is not None and done_at > disturbance["step"]


def routing_arrays(episodes: list[dict]) -> dict[str, np.ndarray]:
    """routing.npz's arrays from episode records carrying "routing"."""
    return {f"ep{e['index']}_{name}": array for e in episodes for name, array in e["routing"].items()}


def episode_routing(arrays: dict[str, np.ndarray], index: int) -> tuple[dict[str, np.ndarray], list[str]]:
    """(episode `index`'s routed arrays without the prefix, the ROUTED_KEYS it lacks)."""
    prefix = f"ep{index}_"
    missing = [prefix + k for k in ROUTED_KEYS if prefix + k not in arrays]
    return {k: arrays[prefix + k] for k in ROUTED_KEYS if prefix + k in arrays}, missing
