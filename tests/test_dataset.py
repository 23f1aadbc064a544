"""Training windows, padding and input validation on small real hdf5 files."""

import h5py
import numpy as np
import pytest

from moedp.data.dataset import SequenceDataset, load_episodes, resolve_lowdim, split_demos, window_starts
from moedp.data.hdf5 import DatasetError

from helpers import OBJECT_DIM, write_synthetic

LOWDIM = {"robot0_eef_pos": 3, "robot0_gripper_qpos": 2, "object": OBJECT_DIM}


def test_window_starts_follow_diffusion_policy_padding():
    # one episode of 10 steps, H=16, To=2 (pad_before 1), Ta=8 (pad_after 7): starts -1 .. 10-16+7=1
    starts = window_starts(np.array([[0, 10]]), horizon=16, pad_before=1, pad_after=7)
    assert starts[:, 1].tolist() == [-1, 0, 1]


def test_a_demo_whose_episode_went_on_is_not_padded_past_its_end(tmp_path):
    starts = window_starts(
        np.array([[0, 30], [30, 55]]),
        horizon=16,
        pad_before=1,
        pad_after=7,
        continued=np.array([True, False]),
    )
    assert starts[starts[:, 0] == 0, 1].max() == 30 - 16  # every window's actions are the expert's own
    assert starts[starts[:, 0] == 1, 1].max() == 25 - 16 + 7
    path = write_synthetic(tmp_path / "d.hdf5", lengths=(30, 25))
    with h5py.File(path, "a") as f:
        f["data/demo_0"].attrs["continued"] = True  # as `moedp collect --skill-starts` marks a cut stretch
    ds = SequenceDataset(load_episodes(path, LOWDIM), horizon=16, n_obs_steps=2, n_action_steps=8)
    assert len(ds) == (30 - 16 + 1 + 1) + (25 - 16 + 7 + 1 + 1)


def test_windows_are_edge_padded_inside_their_episode(tmp_path):
    path = write_synthetic(tmp_path / "d.hdf5", lengths=(30, 25))
    ds = SequenceDataset(load_episodes(path, LOWDIM), horizon=16, n_obs_steps=2, n_action_steps=8)
    assert len(ds) == (30 - 16 + 7 + 1 + 1) + (25 - 16 + 7 + 1 + 1)
    first = ds[0]  # starts one step before the episode: step 0 repeated
    assert first["obs"]["robot0_eef_pos"][:, 0].tolist() == [0.0, 0.0]
    np.testing.assert_allclose(first["action"][:3, 0].numpy(), [0.0, 0.0, 0.01], atol=1e-6)
    last = ds[len(ds) - 1]  # the second episode's last window runs 7 steps past its end
    steps = last["action"][:, 0].numpy() * 100
    np.testing.assert_allclose(steps[-8:], [24] * 8, atol=1e-4)
    assert last["obs"]["robot0_eef_pos"].shape == (2, 3)
    assert last["obs"]["object"].dtype.is_floating_point


def test_batch_gather_equals_stacked_samples(tmp_path):
    # __getitems__ (one gather per key, what the trainer's DataLoader uses) must give exactly the
    # per-window samples stacked, padded windows at both episode ends included
    import torch

    path = write_synthetic(tmp_path / "d.hdf5", lengths=(30, 25), images=True)
    ds = SequenceDataset(load_episodes(path, LOWDIM, cameras=("agentview_image",)), 16, 2, 8)
    indices = [0, len(ds) - 1, 5, 23, 24, 5]  # first/last (padded), the episode boundary, a repeat
    batch = ds.__getitems__(indices)
    samples = [ds[i] for i in indices]
    torch.testing.assert_close(batch["action"], torch.stack([s["action"] for s in samples]), rtol=0, atol=0)
    for key in (*LOWDIM, "agentview_image"):
        torch.testing.assert_close(
            batch["obs"][key], torch.stack([s["obs"][key] for s in samples]), rtol=0, atol=0
        )
    assert batch["obs"]["agentview_image"].dtype == torch.uint8
    loader = torch.utils.data.DataLoader(ds, batch_sampler=[indices], collate_fn=lambda b: b)
    torch.testing.assert_close(next(iter(loader))["action"], batch["action"], rtol=0, atol=0)


def test_images_stay_uint8(tmp_path):
    path = write_synthetic(tmp_path / "d.hdf5", lengths=(20,), images=True)
    eps = load_episodes(path, LOWDIM, cameras=("agentview_image",))
    assert eps.obs["agentview_image"].dtype == np.uint8
    sample = SequenceDataset(eps, 16, 2, 8)[3]
    assert sample["obs"]["agentview_image"].shape == (2, 84, 84, 3)


def test_normalizer_stats_cover_lowdim_and_actions(tmp_path):
    path = write_synthetic(tmp_path / "d.hdf5", lengths=(30,))
    stats = SequenceDataset(load_episodes(path, LOWDIM), 16, 2, 8).normalizer_stats()
    assert set(stats) == {*LOWDIM, "action"}
    assert stats["robot0_eef_pos"]["max"][0] == 29.0 and stats["action"]["min"].shape == (7,)


def test_num_demos_and_split(tmp_path):
    path = write_synthetic(tmp_path / "d.hdf5", lengths=(20, 20, 20))
    assert split_demos(path, 2, 0.0, 0) == (["demo_0", "demo_1"], [])
    train, valid = split_demos(path, None, 0.34, 0)
    assert len(valid) == 1 and sorted(train + valid) == ["demo_0", "demo_1", "demo_2"]
    with pytest.raises(DatasetError, match="--num-demos 5 requested, the file has 3 demos"):
        split_demos(path, 5, 0.0, 0)


def test_inferred_object_size(tmp_path):
    path = write_synthetic(tmp_path / "d.hdf5")
    assert resolve_lowdim(path, {"robot0_eef_pos": 3, "object": -1}) == {
        "robot0_eef_pos": 3,
        "object": OBJECT_DIM,
    }


def test_missing_key_names_file_and_key(tmp_path):
    path = write_synthetic(tmp_path / "d.hdf5")
    with pytest.raises(
        DatasetError,
        match=r"d\.hdf5: data.key_map maps policy.encoder.lowdim key 'object' to "
        r"'object-state', which is not in 'data/demo_0/obs' \(it has object, robot0_eef_pos",
    ):
        load_episodes(path, LOWDIM, key_map={"object": "object-state"})
    with pytest.raises(
        DatasetError, match=r"policy.encoder.cameras key 'front_image' is not in 'data/demo_0/obs'"
    ):
        load_episodes(path, LOWDIM, cameras=("front_image",))
    # the README's example on a file that already stores obs/object: one line, no AttributeError
    with pytest.raises(DatasetError, match=r"maps policy.encoder.lowdim key 'object' to 'object-state'"):
        resolve_lowdim(path, {"object": -1}, key_map={"object": "object-state"})


def test_shape_mismatch_names_key_and_shapes(tmp_path):
    path = write_synthetic(tmp_path / "d.hdf5")
    with pytest.raises(
        DatasetError,
        match=r"'data/demo_0/obs/object' has shape \(30, 5\), "
        r"policy.encoder.lowdim\['object'\] is 9",
    ):
        load_episodes(path, {**LOWDIM, "object": 9})
    with pytest.raises(
        DatasetError, match=r"'data/demo_0/actions' has shape \(30, 7\), policy.action_dim is 6"
    ):
        load_episodes(path, LOWDIM, action_dim=6)


def test_key_map_reads_robomimic_names(tmp_path):
    path = write_synthetic(tmp_path / "d.hdf5")
    with h5py.File(path, "a") as f:  # rename as robomimic's datasets call it
        for demo in f["data"]:
            f.move(f"data/{demo}/obs/object", f"data/{demo}/obs/object-state")
    eps = load_episodes(path, LOWDIM, key_map={"object": "object-state"})
    assert eps.obs["object"].shape[1] == OBJECT_DIM


def test_empty_and_non_hdf5_files_fail_clearly(tmp_path):
    empty = tmp_path / "empty.hdf5"
    empty.write_bytes(b"")
    with pytest.raises(DatasetError, match="empty.hdf5: file is empty"):
        load_episodes(empty, LOWDIM)
    text = tmp_path / "notes.hdf5"
    text.write_text("not a dataset")
    with pytest.raises(DatasetError, match="notes.hdf5: not an hdf5 file"):
        load_episodes(text, LOWDIM)


def test_filter_keys_pick_training_and_validation_demos(tmp_path):
    from external_formats import write_mimicgen_hdf5

    path = write_mimicgen_hdf5(tmp_path / "mg.hdf5", valid=("demo_3",))
    train = ["demo_0", "demo_1", "demo_2", "demo_4"]
    assert split_demos(path, None, 0.0, 0, filter_key="auto") == (train, ["demo_3"])  # robomimic's default
    assert split_demos(path, None, 0.0, 0, filter_key="valid") == (["demo_3"], [])
    assert split_demos(path, 2, 0.0, 0, filter_key="train") == (train[:2], ["demo_3"])
    assert split_demos(path, None, 0.0, 0, filter_key=None) == ([f"demo_{i}" for i in range(5)], [])
    plain = write_synthetic(tmp_path / "plain.hdf5")
    with h5py.File(plain, "a") as f:
        del f["mask"]
    assert split_demos(plain, None, 0.0, 0, filter_key="auto") == (["demo_0", "demo_1", "demo_2"], [])
    with pytest.raises(DatasetError, match=r"mg\.hdf5: no filter key 'mask/test'; the file has train, valid"):
        split_demos(path, None, 0.0, 0, filter_key="test")
    with pytest.raises(DatasetError, match=r"--num-demos 5 requested, 'mask/train' holds 4 demos"):
        split_demos(path, 5, 0.0, 0, filter_key="auto")


@pytest.mark.parametrize(
    "sets, message",
    [
        (
            ['data.key_map={"object": "object-state"}'],  # the README's old example on a file with obs/object
            "maps policy.encoder.lowdim key 'object' to 'object-state', which is not in 'data/demo_0/obs'",
        ),
        (
            ['policy.encoder.cameras=["agentview_image"]'],
            "policy.encoder.cameras key 'agentview_image' is not in",
        ),
        (["data.filter_key=test"], "no filter key 'mask/test'; the file has train, valid"),
        (["policy.action_dim=6"], "'data/demo_0/actions' has shape (30, 7), policy.action_dim is 6"),
    ],
)
def test_train_dataset_errors_name_the_option(tmp_path, sets, message):
    from moedp.cli import main

    path = write_synthetic(tmp_path / "d.hdf5")
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--dataset", path, "--out", str(out), *[a for s in sets for a in ("--set", s)]])
    assert str(exit_info.value).startswith(f"moedp train: error: {path}: ") and message in str(
        exit_info.value
    )
    assert not out.exists()


def test_train_error_is_one_line_without_debug(tmp_path):
    import subprocess
    import sys

    path = write_synthetic(tmp_path / "d.hdf5")
    args = [
        sys.executable,
        "-m",
        "moedp",
        "train",
        "--dataset",
        path,
        "--out",
        str(tmp_path / "run"),
        "--set",
        "data.filter_key=test",
    ]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [
        f"moedp train: error: {path}: no filter key 'mask/test'; the file has train, valid"
    ]
    debug = subprocess.run([*args, "--debug"], capture_output=True, text=True, timeout=300)
    assert debug.returncode == 1 and "Traceback" in debug.stderr and "DatasetError" in debug.stderr
