"""Demonstration files laid out the way other tools write them, built from their published layouts
(shared by the data, analysis and docs tests).

MimicGen (a generated or prepared source dataset): robomimic's hdf5 (data/demo_i/{obs, actions,
rewards, dones, states}, attrs num_samples; data.attrs env_args and total; mask/train and
mask/valid as byte strings) plus data/demo_i/datagen_info/{eef_pose (T, 4, 4), target_pose
(T, 4, 4), gripper_action (T, 1), object_poses/<object> (T, 4, 4), subtask_term_signals/<signal>
(T,)}. No data.attrs["subtask_names"] and no per-step `subtask`: a signal is the env's current
check (a grasp is 1 while the object is held), not latched.
"""

from __future__ import annotations

import json

import h5py
import numpy as np

MIMICGEN_OBJECT_DIM = 14
# three subtasks end where these first turn 1; the final one has none (MimicGen's task spec).
# Alphabetical order (grasp_1, grasp_2, stack_1) is not the task's: the reader must order by onset.
MIMICGEN_SIGNALS = ("grasp_1", "stack_1", "grasp_2")


def mimicgen_boundaries(length: int) -> list[int]:
    """Steps at which each signal of MIMICGEN_SIGNALS first turns 1."""
    return [length // 4, length // 2, 3 * length // 4]


def write_mimicgen_hdf5(path, lengths=(40, 36, 44, 48, 32), valid=("demo_3",), images=False):
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(
            {"env_name": "StackThree_D0", "type": 1, "env_kwargs": {"robots": ["Panda"], "control_freq": 20}}
        )
        data.attrs["total"] = sum(lengths)
        for i, n in enumerate(lengths):
            demo = data.create_group(f"demo_{i}")
            demo.attrs["num_samples"] = n
            t = np.arange(n, dtype=np.float64)
            demo["obs/robot0_eef_pos"] = np.stack([t, rng.normal(size=n), rng.normal(size=n)], axis=1)
            demo["obs/robot0_eef_quat"] = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
            demo["obs/robot0_gripper_qpos"] = rng.uniform(-0.04, 0.04, size=(n, 2))
            demo["obs/object"] = rng.normal(size=(n, MIMICGEN_OBJECT_DIM))
            demo.attrs["model_file"] = "<mujoco model='stack_three'/>"
            for camera in ("agentview_image", "robot0_eye_in_hand_image") if images else ():
                demo[f"obs/{camera}"] = rng.integers(0, 256, size=(n, 84, 84, 3), dtype=np.uint8)
            demo["actions"] = np.clip(rng.normal(size=(n, 7)), -1, 1)
            demo["rewards"] = np.zeros(n)
            demo["dones"] = (t == n - 1).astype(np.int64)
            demo["states"] = rng.normal(size=(n, 12))
            info = demo.create_group("datagen_info")
            info["eef_pose"] = np.tile(np.eye(4), (n, 1, 1))
            info["target_pose"] = np.tile(np.eye(4), (n, 1, 1))
            info["gripper_action"] = np.sign(rng.normal(size=(n, 1)))
            for obj in ("cubeA", "cubeB", "cubeC"):
                info[f"object_poses/{obj}"] = np.tile(np.eye(4), (n, 1, 1))
            grasp_1, stack_1, grasp_2 = mimicgen_boundaries(n)
            signals = {  # current checks: the first grasp ends when cube A is released on B
                "grasp_1": (t >= grasp_1) & (t < stack_1 + 2),
                "stack_1": t >= stack_1,
                "grasp_2": t >= grasp_2,
            }
            for name in sorted(signals):  # h5py lists them alphabetically whatever the order here
                info[f"subtask_term_signals/{name}"] = signals[name].astype(np.int64)
        names = [f"demo_{i}" for i in range(len(lengths))]
        f["mask/train"] = np.array([n for n in names if n not in valid], dtype="S")
        f["mask/valid"] = np.array(list(valid), dtype="S")
    return str(path)


def mimicgen_labels(length: int) -> np.ndarray:
    """The subtask index per step that the term signals of one demo encode."""
    t = np.arange(length)
    return sum((t >= b).astype(np.int64) for b in mimicgen_boundaries(length))
