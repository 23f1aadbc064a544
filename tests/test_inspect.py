"""`moedp inspect` and training on a file laid out the way MimicGen writes its generated datasets."""

import json
import re

import h5py
import numpy as np

from moedp.cli import main as moedp
from moedp.data.inspect import hdf5_summary

LENGTHS = (20, 24, 18)
OBJECT_DIM = 14


def write_mimicgen_file(path) -> None:
    """MimicGen's layout (robomimic's plus datagen_info): env_args JSON on `data`, no moedp
    subtask labels, 84x84 cameras, 4x4 poses under datagen_info, filter keys in `mask`."""
    rng = np.random.default_rng(0)
    env_args = {"env_name": "Stack_D0", "type": 1,
                "env_kwargs": {"robots": ["Panda"], "controller_configs": {"type": "OSC_POSE"}, "camera_names":
                               ["agentview", "robot0_eye_in_hand"], "camera_heights": 84, "camera_widths": 84}}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(env_args)
        data.attrs["total"] = sum(LENGTHS)
        for i, n in enumerate(LENGTHS):
            demo = data.create_group(f"demo_{i}")
            demo.attrs["num_samples"] = n
            demo.attrs["model_file"] = "<mujoco model='stack'/>"
            demo.create_dataset("actions", data=np.clip(rng.normal(scale=0.5, size=(n, 7)), -1, 1))
            demo.create_dataset("states", data=rng.normal(size=(n, 45)))
            demo.create_dataset("rewards", data=np.zeros(n))
            demo.create_dataset("dones", data=(np.arange(n) == n - 1).astype(np.int64))
            obs = demo.create_group("obs")
            for cam in ("agentview_image", "robot0_eye_in_hand_image"):
                obs.create_dataset(cam, data=rng.integers(0, 256, (n, 84, 84, 3), dtype=np.uint8))
            obs.create_dataset("robot0_eef_pos", data=rng.normal(size=(n, 3)))
            obs.create_dataset("robot0_eef_quat", data=rng.normal(size=(n, 4)))
            obs.create_dataset("robot0_gripper_qpos", data=rng.normal(size=(n, 2)))
            obs.create_dataset("object", data=rng.normal(size=(n, OBJECT_DIM)))
            info = demo.create_group("datagen_info")
            info.create_dataset("eef_pose", data=np.tile(np.eye(4), (n, 1, 1)))
            info.create_dataset("target_pose", data=np.tile(np.eye(4), (n, 1, 1)))
            info.create_dataset("gripper_action", data=rng.normal(size=(n, 1)))
            info.create_dataset("object_poses/cubeA", data=np.tile(np.eye(4), (n, 1, 1)))
            info.create_dataset("subtask_term_signals/grasp", data=(np.arange(n) > n // 2).astype(np.int64))
        f.create_dataset("mask/train", data=np.array([b"demo_0", b"demo_1"]))
        f.create_dataset("mask/valid", data=np.array([b"demo_2"]))


def test_inspect_a_mimicgen_file(tmp_path, capsys):
    path = tmp_path / "stack_d0.hdf5"
    write_mimicgen_file(path)
    s = hdf5_summary(path)
    assert s["demos"] == 3 and s["steps"] == sum(LENGTHS) and s["action_dim"] == 7
    assert s["obs"]["agentview_image"] == {"shape": [84, 84, 3], "dtype": "uint8"}
    assert s["obs"]["object"] == {"shape": [OBJECT_DIM], "dtype": "float64"}
    assert s["env_args"]["env_name"] == "Stack_D0" and s["masks"] == {"train": 2, "valid": 1}
    assert "subtask_term_signals/grasp" in s["datagen_info"] and "subtasks" not in s
    with h5py.File(path, "r") as f:
        actions = np.concatenate([f[f"data/demo_{i}/actions"][()] for i in range(3)])
    np.testing.assert_allclose(s["action_min"], actions.min(0))
    np.testing.assert_allclose(s["action_max"], actions.max(0))

    assert moedp(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "3 demos, 62 steps" in out and re.search(r"agentview_image +\(84, 84, 3\)  uint8", out)
    assert "datagen_info (MimicGen)" in out and '"env_name": "Stack_D0"' in out


def test_inspect_our_file_reports_subtasks(tmp_path, capsys):
    from helpers import write_synthetic

    path = write_synthetic(tmp_path / "ours.hdf5", lengths=(10, 6))
    assert hdf5_summary(path)["subtasks"] == {"a": 5 + 3, "b": 5 + 3}
    assert moedp(["inspect", path]) == 0
    assert "subtasks (steps labelled): a (8), b (8)" in capsys.readouterr().out


def test_inspect_errors_name_the_file(tmp_path):
    import pytest

    bad = tmp_path / "notes.hdf5"
    bad.write_text("not hdf5")
    with pytest.raises(SystemExit, match=r"notes\.hdf5: not an hdf5 file"):
        moedp(["inspect", str(bad)])


def test_train_on_a_mimicgen_file_with_key_map(tmp_path):
    path = tmp_path / "stack_d0.hdf5"
    write_mimicgen_file(path)
    run = tmp_path / "run"
    # a camera under another name than the file's, through data.key_map
    sets = ['policy.encoder.cameras=["front_image"]', 'data.key_map={"front_image": "agentview_image"}',
            "policy.encoder.backbone_width=0.125", "policy.encoder.num_keypoints=4",
            "policy.encoder.camera_feature_dim=8", "policy.unet.down_dims=[8,16]", "policy.unet.step_embed_dim=8",
            "optim.batch_size=4", "optim.max_steps=2", "optim.warmup_steps=1", "log.every_steps=1",
            "log.tensorboard=false", "eval.every_epochs=0"]
    args = ["train", "--dataset", str(path), "--policy", "moe_dp", "--preset", "cpu_lowdim", "--out", str(run)]
    assert moedp(args + [a for s in sets for a in ("--set", s)]) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["policy"]["encoder"]["lowdim"]["object"] == OBJECT_DIM  # inferred from the file
    assert json.loads((run / "summary.json").read_text())["step"] == 2
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert any("train/load_balance_loss" in m for m in metrics)
