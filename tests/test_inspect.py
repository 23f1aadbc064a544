"""`moedp inspect` on files laid out the way MimicGen and LeRobot write them, and training on the
MimicGen one."""

import json
import re

import h5py
import numpy as np
import pytest

from moedp.cli import main as moedp
from moedp.data.inspect import hdf5_summary, lerobot_summary

from external_formats import MIMICGEN_OBJECT_DIM, MIMICGEN_SIGNALS, mimicgen_labels, write_mimicgen_hdf5

LENGTHS = (20, 24, 18)


@pytest.fixture
def mimicgen_file(tmp_path):
    return write_mimicgen_hdf5(
        tmp_path / "stack_three_d0.hdf5", lengths=LENGTHS, valid=("demo_2",), images=True
    )


def test_inspect_a_mimicgen_file(mimicgen_file, capsys):
    s = hdf5_summary(mimicgen_file)
    assert s["demos"] == 3 and s["steps"] == sum(LENGTHS) and s["action_dim"] == 7
    assert s["obs"]["agentview_image"] == {"shape": [84, 84, 3], "dtype": "uint8"}
    assert s["obs"]["object"] == {"shape": [MIMICGEN_OBJECT_DIM], "dtype": "float64"}
    assert s["env_args"]["env_name"] == "StackThree_D0" and s["masks"] == {"train": 2, "valid": 1}
    assert "subtask_term_signals/grasp_1" in s["datagen_info"]
    # subtask labels from the term signals, in task order (not h5py's alphabetical one)
    counts = np.bincount(np.concatenate([mimicgen_labels(n) for n in LENGTHS]), minlength=4)
    assert s["subtasks"] == dict(zip([*MIMICGEN_SIGNALS, "final"], counts.tolist()))
    assert s["subtask_source"] == "term_signals"
    with h5py.File(mimicgen_file, "r") as f:
        actions = np.concatenate([f[f"data/demo_{i}/actions"][()] for i in range(3)])
    np.testing.assert_allclose(s["action_min"], actions.min(0))
    np.testing.assert_allclose(s["action_max"], actions.max(0))

    assert moedp(["inspect", str(mimicgen_file)]) == 0
    out = capsys.readouterr().out
    assert "3 demos, 62 steps" in out and re.search(r"agentview_image +\(84, 84, 3\)  uint8", out)
    assert "datagen_info (MimicGen)" in out and '"env_name": "StackThree_D0"' in out
    assert "subtasks (steps labelled, from datagen_info/subtask_term_signals): grasp_1 (" in out


def test_inspect_a_lerobot_folder_gives_the_hdf5_summary(tmp_path, capsys):
    from test_lerobot import ACTION_DIM, write_lerobot_v3
    from test_lerobot import LENGTHS as EPISODES

    folder = write_lerobot_v3(tmp_path / "so100")
    s = lerobot_summary(folder)
    assert s["demos"] == 3 and s["steps"] == sum(EPISODES) and s["action_dim"] == ACTION_DIM
    assert s["length"] == {
        "min": min(EPISODES),
        "mean": pytest.approx(np.mean(EPISODES)),
        "max": max(EPISODES),
    }
    # write_lerobot_v3's action is [episode, t / 10, -t / 10]
    assert s["action_min"] == pytest.approx([0, 0, -(max(EPISODES) - 1) / 10])
    assert s["action_max"] == pytest.approx([2, (max(EPISODES) - 1) / 10, 0])
    assert s["features"]["observation.images.top"]["key"] == "top_image"
    assert moedp(["inspect", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "3 episodes, 36 frames at 10 fps (length 10 / 12.0 / 14 min/mean/max)" in out
    assert "actions: (3,) per step, range per dim [0, 2], [0, 1.3], [-1.3, 0]" in out


def test_inspect_our_file_reports_subtasks(tmp_path, capsys):
    from helpers import write_synthetic

    path = write_synthetic(tmp_path / "ours.hdf5", lengths=(10, 6))
    assert hdf5_summary(path)["subtasks"] == {"a": 5 + 3, "b": 5 + 3}
    assert moedp(["inspect", path]) == 0
    assert "subtasks (steps labelled): a (8), b (8)" in capsys.readouterr().out


def test_inspect_errors_name_the_file(tmp_path):
    bad = tmp_path / "notes.hdf5"
    bad.write_text("not hdf5")
    with pytest.raises(SystemExit, match=r"notes\.hdf5: not an hdf5 file"):
        moedp(["inspect", str(bad)])


def test_train_on_a_mimicgen_file_with_key_map(mimicgen_file, tmp_path, capsys):
    run = tmp_path / "run"
    # a camera under another name than the file's, through data.key_map
    sets = [
        'policy.encoder.cameras=["front_image"]',
        'data.key_map={"front_image": "agentview_image"}',
        "policy.encoder.backbone_width=0.125",
        "policy.encoder.num_keypoints=4",
        "policy.encoder.camera_feature_dim=8",
        "policy.unet.down_dims=[8,16]",
        "policy.unet.step_embed_dim=8",
        "optim.batch_size=4",
        "optim.max_steps=2",
        "optim.warmup_steps=1",
        "log.every_steps=1",
        "log.tensorboard=false",
        "eval.every_epochs=0",
    ]
    args = [
        "train",
        "--dataset",
        str(mimicgen_file),
        "--policy",
        "moe_dp",
        "--preset",
        "cpu_lowdim",
        "--out",
        str(run),
    ]
    assert moedp(args + [a for s in sets for a in ("--set", s)]) == 0
    # robomimic's filter keys: mask/train trains, mask/valid gives the validation loss
    assert "2 training demos, 1 for valid/loss (data.filter_key auto" in capsys.readouterr().out
    config = json.loads((run / "config.json").read_text())
    assert config["policy"]["encoder"]["lowdim"]["object"] == MIMICGEN_OBJECT_DIM  # inferred from the file
    assert config["policy"]["action_dim"] == 7 and config["data"]["dataset"] == str(mimicgen_file)
    assert json.loads((run / "summary.json").read_text())["step"] == 2
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert any("train/load_balance_loss" in m for m in metrics)
    assert any("valid/loss" in m for m in metrics)
