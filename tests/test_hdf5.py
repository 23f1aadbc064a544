"""Robomimic-layout hdf5: round trip, atomic writes, clear reader errors (no robosuite needed)."""

import json

import h5py
import numpy as np
import pytest

from moedp.data.hdf5 import (
    DatasetError,
    DatasetWriter,
    DemoFile,
    read_demo,
    subtask_term_signals,
    write_dataset,
)

SUBTASKS = ["pick_a", "place_a", "pick_b"]
ENV_ARGS = {
    "env_name": "toy",
    "type": 1,
    "env_kwargs": {"control_freq": 20},
    "task": "toy",
    "observations": "image",
    "disturbance": None,
}


def make_demo(rng, steps, subtask_changes=(3, 7)):
    subtask = np.searchsorted(np.array(subtask_changes), np.arange(steps), side="right")
    return {
        "obs": {
            "robot0_eef_pos": rng.normal(size=(steps, 3)),
            "agentview_image": rng.integers(0, 256, size=(steps, 8, 8, 3), dtype=np.uint8),
        },
        "actions": rng.uniform(-1, 1, size=(steps, 7)),
        "rewards": np.r_[np.zeros(steps - 1), 1.0],
        "dones": np.r_[np.zeros(steps - 1, dtype=int), 1],
        "states": rng.normal(size=(steps, 20)),
        "subtask": subtask,
    }


def test_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    demos = [make_demo(rng, steps) for steps in (10, 12, 9)]
    out = tmp_path / "toy.hdf5"
    assert write_dataset(out, demos, ENV_ARGS, SUBTASKS) == ["demo_0", "demo_1", "demo_2"]
    assert not (tmp_path / "toy.hdf5.tmp").exists()

    with DemoFile(out) as f:
        assert f.env_args == ENV_ARGS and f.demos == ["demo_0", "demo_1", "demo_2"]
        assert f.subtask_names == SUBTASKS
        for name, demo in zip(f.demos, demos):
            back = f.read_demo(name)
            for key in ("actions", "rewards", "dones", "states", "subtask"):
                np.testing.assert_array_equal(back[key], demo[key])
            for key, value in demo["obs"].items():
                np.testing.assert_array_equal(back["obs"][key], value)
            assert back["obs"]["agentview_image"].dtype == np.uint8
        train, valid = f.mask("train"), f.mask("valid")
        assert sorted(train + valid) == f.demos and not set(train) & set(valid) and len(valid) == 1

    with h5py.File(out, "r") as f:  # the raw layout robomimic tools expect
        assert f["data"].attrs["total"] == 31
        assert json.loads(f["data"].attrs["env_args"])["env_name"] == "toy"
        assert f["data/demo_1"].attrs["num_samples"] == 12
        assert f["mask/train"].dtype.kind == "S"
        image = f["data/demo_0/obs/agentview_image"]
        assert image.compression == "gzip" and image.chunks == (1, 8, 8, 3)
        signals = f["data/demo_0/datagen_info/subtask_term_signals"]
        assert sorted(signals) == ["pick_a", "place_a"]  # the last subtask ends with the demo


def test_term_signals_start_where_subtask_is_done():
    labels = np.array([0, 0, 1, 1, 1, 2, 2])
    signals = subtask_term_signals(labels, SUBTASKS)
    np.testing.assert_array_equal(signals["pick_a"], [0, 0, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(signals["place_a"], [0, 0, 0, 0, 0, 1, 1])
    # latched: a relapse (object slipped) does not clear the signal
    np.testing.assert_array_equal(
        subtask_term_signals(np.array([0, 1, 0, 1]), SUBTASKS)["pick_a"], [0, 1, 1, 1]
    )


@pytest.mark.parametrize("interrupt", [RuntimeError, KeyboardInterrupt])
def test_error_mid_write_leaves_nothing(tmp_path, interrupt):
    out = tmp_path / "toy.hdf5"
    rng = np.random.default_rng(1)
    with pytest.raises(interrupt):
        with DatasetWriter(out, ENV_ARGS, SUBTASKS) as writer:
            writer.add_demo(make_demo(rng, 10))
            raise interrupt("stop")
    assert list(tmp_path.iterdir()) == []


def test_existing_file_survives_failed_rewrite(tmp_path):
    out = tmp_path / "toy.hdf5"
    rng = np.random.default_rng(2)
    write_dataset(out, [make_demo(rng, 10)], ENV_ARGS, SUBTASKS)
    bad = make_demo(rng, 10)
    bad["actions"] = bad["actions"][:5]
    with pytest.raises(DatasetError, match="differ in length"):
        write_dataset(out, [make_demo(rng, 10), bad], ENV_ARGS, SUBTASKS)
    with DemoFile(out) as f:
        assert f.demos == ["demo_0"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["toy.hdf5"]


def test_writer_rejects_bad_demos(tmp_path):
    rng = np.random.default_rng(3)
    no_states = make_demo(rng, 10)
    del no_states["states"]
    with pytest.raises(DatasetError, match="states"):
        write_dataset(tmp_path / "a.hdf5", [no_states], ENV_ARGS, SUBTASKS)
    bad_labels = make_demo(rng, 10)
    bad_labels["subtask"] = bad_labels["subtask"] + 5
    with pytest.raises(DatasetError, match="subtask labels"):
        write_dataset(tmp_path / "b.hdf5", [bad_labels], ENV_ARGS, SUBTASKS)
    with pytest.raises(DatasetError, match="no demos"):
        write_dataset(tmp_path / "c.hdf5", [], ENV_ARGS, SUBTASKS)
    assert list(tmp_path.iterdir()) == []


def test_reader_errors_name_file_and_key(tmp_path):
    missing = tmp_path / "missing.hdf5"
    with pytest.raises(FileNotFoundError, match="missing.hdf5"):
        DemoFile(missing)

    empty = tmp_path / "empty.hdf5"
    empty.write_bytes(b"")
    with pytest.raises(DatasetError, match=r"empty\.hdf5: file is empty"):
        DemoFile(empty)

    text = tmp_path / "notes.hdf5"
    text.write_text("not a dataset\n")
    with pytest.raises(DatasetError, match=r"notes\.hdf5: not an hdf5 file"):
        DemoFile(text)

    no_data = tmp_path / "no_data.hdf5"
    h5py.File(no_data, "w").close()
    with pytest.raises(DatasetError, match=r"no_data\.hdf5: missing key 'data'"):
        with DemoFile(no_data) as f:
            f.demos

    no_demos = tmp_path / "no_demos.hdf5"
    with h5py.File(no_demos, "w") as f:
        f.create_group("data")
    with pytest.raises(DatasetError, match=r"no_demos\.hdf5: 'data' holds no demos"):
        with DemoFile(no_demos) as f:
            f.demos
    with pytest.raises(DatasetError, match=r"no_demos\.hdf5: missing attribute 'data.attrs\['env_args'\]'"):
        with DemoFile(no_demos) as f:
            f.env_args

    out = tmp_path / "toy.hdf5"
    write_dataset(out, [make_demo(np.random.default_rng(4), 10)], ENV_ARGS, SUBTASKS)
    with pytest.raises(DatasetError, match=r"toy\.hdf5: missing key 'data/demo_7'"):
        read_demo(out, 7)
    with h5py.File(out, "a") as f:
        del f["data/demo_0/actions"]
    with pytest.raises(DatasetError, match=r"toy\.hdf5: missing key 'data/demo_0/actions'"):
        read_demo(out, "demo_0")


def test_reading_needs_no_robosuite():
    import subprocess
    import sys

    code = (
        "import sys, moedp.data.hdf5; assert 'robosuite' not in sys.modules and 'mujoco' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_subtask_labels_from_mimicgen_term_signals(tmp_path):
    from external_formats import MIMICGEN_SIGNALS, mimicgen_labels, write_mimicgen_hdf5

    path = write_mimicgen_hdf5(tmp_path / "mg.hdf5", lengths=(40, 36), valid=("demo_1",))
    with DemoFile(path) as f:
        # ordered by when each signal first turns 1, not alphabetically; the last subtask has no signal
        assert f.subtask_names == [*MIMICGEN_SIGNALS, "final"]
        for demo, n in (("demo_0", 40), ("demo_1", 36)):
            # grasp_1 drops back to 0 after the release: the subtask still ends where it first turned 1
            np.testing.assert_array_equal(f.subtask_labels(demo), mimicgen_labels(n))
        assert (
            f.filter_keys == ["train", "valid"]
            and f.mask("train") == ["demo_0"]
            and f.mask("valid") == ["demo_1"]
        )
        with pytest.raises(
            DatasetError, match=r"mg\.hdf5: no filter key 'mask/test'; the file has train, valid"
        ):
            f.mask("test")


def test_term_signals_give_back_our_own_labels(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "ours.hdf5"
    write_dataset(path, [make_demo(rng, 12), make_demo(rng, 9, (2, 8))], ENV_ARGS, SUBTASKS)
    with h5py.File(path, "a") as f:  # what a tool that keeps only MimicGen's keys would leave
        del f["data"].attrs["subtask_names"]
        for demo in ("demo_0", "demo_1"):
            f[f"data/{demo}/stored"] = f[f"data/{demo}/subtask"][()]
            del f[f"data/{demo}/subtask"]
    with DemoFile(path) as f:
        assert f.subtask_names == [*SUBTASKS[:-1], "final"]
        for demo in ("demo_0", "demo_1"):
            np.testing.assert_array_equal(f.subtask_labels(demo), f._file[f"data/{demo}/stored"][()])


def test_no_subtask_labels_is_one_line(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "plain.hdf5"
    write_dataset(path, [make_demo(rng, 12)], ENV_ARGS, SUBTASKS)
    with h5py.File(path, "a") as f:  # a plain robomimic file: no labels of either kind
        del f["data"].attrs["subtask_names"]
        del f["data/demo_0/subtask"], f["data/demo_0/datagen_info"]
    with DemoFile(path) as f:
        with pytest.raises(
            DatasetError,
            match=r"plain\.hdf5: no subtask labels: 'data' has no attribute "
            r"'subtask_names' and 'data/demo_0' no 'datagen_info/subtask_term_signals'",
        ):
            f.subtask_names


def test_merge_keeps_every_demo_in_order_with_its_continued_mark_and_sources(tmp_path, capsys):
    from moedp.cli import main

    rng = np.random.default_rng(1)
    home, starts = tmp_path / "home.hdf5", tmp_path / "starts.hdf5"
    homes = [make_demo(rng, 10), make_demo(rng, 12)]
    stretches = [make_demo(rng, 9), make_demo(rng, 11)]
    write_dataset(home, homes, ENV_ARGS, SUBTASKS)
    with DatasetWriter(starts, {**ENV_ARGS, "start_spread": 0.1, "skill_starts": 0.5}, SUBTASKS) as writer:
        writer.add_demo(stretches[0], continued=True)
        writer.add_demo(stretches[1])
    out = tmp_path / "both.hdf5"
    assert main(["merge", str(home), str(starts), "--out", str(out)]) == 0
    assert "wrote 4 demos from 2 files" in capsys.readouterr().out
    with DemoFile(out) as f:
        assert f.subtask_names == SUBTASKS and len(f.demos) == 4
        for name, demo in zip(f.demos, [*homes, *stretches]):
            np.testing.assert_array_equal(f.read_demo(name)["actions"], demo["actions"])
        assert [f.continued(d) for d in f.demos] == [False, False, True, False]
        assert "start_spread" not in f.env_args  # the merge is not all random starts
        assert f.env_args["merged"] == [
            {"file": "home.hdf5", "demos": 2},
            {"file": "starts.hdf5", "demos": 2, "start_spread": 0.1, "skill_starts": 0.5},
        ]
        assert sorted(f.mask("train") + f.mask("valid")) == f.demos

    unlabelled = tmp_path / "unlabelled.hdf5"  # e.g. a file of another tool, without per-step states
    with h5py.File(unlabelled, "w") as f:
        f.create_group("data")
        f["data"].attrs["env_args"] = json.dumps(ENV_ARGS)
        f["data"].attrs["subtask_names"] = json.dumps(SUBTASKS)
        f.create_dataset("data/demo_0/actions", data=np.zeros((4, 7)))
        f.create_dataset("data/demo_0/obs/robot0_eef_pos", data=np.zeros((4, 3)))
    with pytest.raises(SystemExit, match=r"unlabelled.hdf5: demo_0: demo lacks \['rewards'"):
        main(["merge", str(home), str(unlabelled), "--out", str(tmp_path / "z.hdf5")])
    other = tmp_path / "other.hdf5"
    write_dataset(other, [make_demo(rng, 10, subtask_changes=(3,))], ENV_ARGS, ["pick_a", "place_a"])
    for argv, message in (
        ([str(home), str(other), "--out", str(tmp_path / "x.hdf5")], "other.hdf5: its subtask_names"),
        ([str(home), str(starts), "--out", str(out)], "already exists; pass --overwrite"),
        ([str(home), str(starts), "--out", str(home)], "is one of the inputs"),
        ([str(home), "--out", str(tmp_path / "y.hdf5")], "two or more"),
    ):
        with pytest.raises(SystemExit, match=message):
            main(["merge", *argv])
    assert not any((tmp_path / n).exists() for n in ("x.hdf5", "z.hdf5")) and not list(tmp_path.glob("*.tmp"))
