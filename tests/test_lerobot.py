"""LeRobot v3 import: a tiny dataset written on disk by the v3 rules, converted and trained from."""

import json

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from moedp.cli import main as moedp
from moedp.data.hdf5 import DatasetError, DemoFile
from moedp.data.lerobot import convert

import helpers

FPS = 10
LENGTHS = (12, 10, 14)  # three episodes, back to back in one parquet and one mp4 per camera
CAMERAS = {"observation.images.top": (48, 64), "observation.images.wrist": (48, 64)}
STATE_DIM, ACTION_DIM = 4, 3
# AV1, as LeRobot writes by default: this PyAV wheel has the SVT-AV1 encoder (and dav1d to decode)
CODEC = "libsvtav1"


def brightness(camera: str, global_frame: int) -> int:
    """Every frame is flat grey, its level telling which frame it is (checked after decoding)."""
    level = 10 + 6 * global_frame
    return level if camera.endswith("top") else 250 - level


def state_of(episode: int, t: int) -> np.ndarray:
    return np.array([episode, t, episode * 100 + t, 0.5], dtype=np.float32)


def subtask_of(t: int, length: int) -> int:
    """A per-frame label column (a user's own): reach for the first third, grasp, then lift."""
    return 3 * t // length


def write_video(path, camera: str, total: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    height, width = CAMERAS[camera]
    with helpers.scheduling_kept(), av.open(str(path), "w") as container:
        stream = container.add_stream(CODEC, rate=FPS)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        for i in range(total):
            image = np.full((height, width, 3), brightness(camera, i), np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def write_lerobot_v3(root, lengths=LENGTHS):
    """meta/{info.json, stats.json, tasks.parquet, episodes/chunk-000/file-000.parquet},
    data/chunk-000/file-000.parquet, videos/<key>/chunk-000/file-000.mp4."""
    total = sum(lengths)
    features = {
        "observation.state": {
            "dtype": "float32",
            "shape": [STATE_DIM],
            "names": [f"s{i}" for i in range(STATE_DIM)],
        },
        "action": {"dtype": "float32", "shape": [ACTION_DIM], "names": ["x", "y", "grip"]},
        **{
            key: {
                "dtype": "video",
                "shape": [h, w, 3],
                "names": ["height", "width", "channels"],
                "info": {"video.fps": FPS, "video.codec": "av1", "video.pix_fmt": "yuv420p"},
            }
            for key, (h, w) in CAMERAS.items()
        },
        **{
            key: {"dtype": dtype, "shape": [1], "names": None}
            for key, dtype in (
                ("timestamp", "float32"),
                ("frame_index", "int64"),
                ("episode_index", "int64"),
                ("index", "int64"),
                ("task_index", "int64"),
                ("subtask_index", "int64"),
            )
        },
    }
    info = {
        "codebase_version": "v3.0",
        "robot_type": "so100",
        "total_episodes": len(lengths),
        "total_frames": total,
        "total_tasks": 2,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 500,
        "fps": FPS,
        "splits": {"train": f"0:{len(lengths)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": features,
    }
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    (root / "meta" / "stats.json").write_text(json.dumps({"action": {"min": [-1] * 3, "max": [1] * 3}}))
    pq.write_table(
        pa.table({"task_index": [0, 1], "task": ["pick the cube", "push the cube"]}),
        root / "meta" / "tasks.parquet",
    )
    rows = {
        k: []
        for k in (
            "observation.state",
            "action",
            "timestamp",
            "frame_index",
            "episode_index",
            "index",
            "task_index",
            "subtask_index",
        )
    }
    episodes = []
    start = 0
    for e, n in enumerate(lengths):
        for t in range(n):
            rows["observation.state"].append(state_of(e, t).tolist())
            rows["action"].append([e, t / 10, -t / 10])
            rows["timestamp"].append(t / FPS)
            rows["frame_index"].append(t)
            rows["episode_index"].append(e)
            rows["index"].append(start + t)
            rows["task_index"].append(e % 2)
            rows["subtask_index"].append(subtask_of(t, n))
        episode = {
            "episode_index": e,
            "tasks": [["pick the cube", "push the cube"][e % 2]],
            "length": n,
            "data/chunk_index": 0,
            "data/file_index": 0,
            "dataset_from_index": start,
            "dataset_to_index": start + n,
            "meta/episodes/chunk_index": 0,
            "meta/episodes/file_index": 0,
        }
        for key in CAMERAS:  # the episode's span inside the shared mp4
            episode |= {
                f"videos/{key}/chunk_index": 0,
                f"videos/{key}/file_index": 0,
                f"videos/{key}/from_timestamp": start / FPS,
                f"videos/{key}/to_timestamp": (start + n) / FPS,
            }
        episodes.append(episode)
        start += n
    schema = pa.schema(
        [
            ("observation.state", pa.list_(pa.float32(), STATE_DIM)),
            ("action", pa.list_(pa.float32(), ACTION_DIM)),
            ("timestamp", pa.float32()),
            ("frame_index", pa.int64()),
            ("episode_index", pa.int64()),
            ("index", pa.int64()),
            ("task_index", pa.int64()),
            ("subtask_index", pa.int64()),
        ]
    )
    pq.write_table(pa.table(rows, schema=schema), root / "data" / "chunk-000" / "file-000.parquet")
    pq.write_table(
        pa.Table.from_pylist(episodes), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    )
    for key in CAMERAS:
        write_video(root / "videos" / key / "chunk-000" / "file-000.mp4", key, total)
    return root


@pytest.fixture(scope="module")
def lerobot_dir(tmp_path_factory):
    return write_lerobot_v3(tmp_path_factory.mktemp("lerobot") / "so100_pick")


def test_convert_maps_rows_and_frames_to_their_episode(lerobot_dir, tmp_path):
    out = convert(lerobot_dir, tmp_path / "converted.hdf5", image_size=(24, 32))
    with DemoFile(out) as f:
        assert f.demos == ["demo_0", "demo_1", "demo_2"]
        assert f.subtask_names == ["episode"]
        source = f.env_args["source"]
        assert source["format"] == "lerobot" and source["tasks"] == ["pick the cube", "push the cube"]
        assert source["features"]["observation.images.top"] == "top_image"
        start = 0
        for e, n in enumerate(LENGTHS):
            demo = f.read_demo(e)
            assert set(demo["obs"]) == {"state", "top_image", "wrist_image"}
            np.testing.assert_allclose(demo["obs"]["state"], np.stack([state_of(e, t) for t in range(n)]))
            np.testing.assert_allclose(demo["actions"][:, 1], np.arange(n) / 10, rtol=1e-6)
            assert demo["dones"].tolist() == [0] * (n - 1) + [1]
            for cam in ("top", "wrist"):
                frames = demo["obs"][f"{cam}_image"]
                assert frames.shape == (n, 24, 32, 3) and frames.dtype == np.uint8
                # the frame at from_timestamp + t / fps, not a neighbour (levels are 6 apart)
                expected = [brightness(cam, start + t) for t in range(n)]
                np.testing.assert_allclose(frames.reshape(n, -1).mean(1), expected, atol=3)
            start += n
    assert not list(tmp_path.glob("*.tmp"))


def test_convert_selected_features_and_episodes(lerobot_dir, tmp_path):
    out = convert(
        lerobot_dir, tmp_path / "sub.hdf5", cameras=[], key_map={"observation.state": "joints"}, episodes=[2]
    )
    with DemoFile(out) as f:
        assert f.demos == ["demo_0"]
        demo = f.read_demo(0)
        assert set(demo["obs"]) == {"joints"} and len(demo["actions"]) == LENGTHS[2]
        assert demo["obs"]["joints"][0, 0] == 2  # episode index 2's first row


def test_bad_input_names_the_file_and_key(lerobot_dir, tmp_path):
    with pytest.raises(DatasetError, match=r"meta/info\.json: not found; expected a LeRobot v3"):
        convert(tmp_path, tmp_path / "x.hdf5")
    with pytest.raises(
        DatasetError, match=r"feature 'observation.velocity' not in 'features'.*observation.state"
    ):
        convert(lerobot_dir, tmp_path / "x.hdf5", lowdim=["observation.velocity"])

    old = write_lerobot_v3(tmp_path / "old", lengths=(3,))
    info = json.loads((old / "meta" / "info.json").read_text())
    (old / "meta" / "info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    with pytest.raises(DatasetError, match=r"info\.json: codebase_version 'v2.1', expected 'v3.0'"):
        convert(old, tmp_path / "x.hdf5")

    (old / "meta" / "info.json").write_text(json.dumps(info))
    data = old / "data" / "chunk-000" / "file-000.parquet"
    pq.write_table(pq.read_table(data).drop_columns(["action"]), data)
    with pytest.raises(DatasetError, match=r"file-000\.parquet: missing column\(s\) \['action'\]"):
        convert(old, tmp_path / "x.hdf5")
    assert not (tmp_path / "x.hdf5").exists()


def test_train_from_a_lerobot_folder_and_resume(lerobot_dir, tmp_path):
    run = tmp_path / "run"
    sets = [
        'policy.encoder.lowdim={"state": -1}',
        f"policy.action_dim={ACTION_DIM}",
        "optim.batch_size=4",
        "optim.max_steps=3",
        "optim.warmup_steps=1",
        "log.every_steps=1",
        "log.tensorboard=false",
        "policy.unet.down_dims=[8,16]",
        "policy.unet.step_embed_dim=8",
        "eval.every_epochs=0",
    ]
    args = [
        "train",
        "--dataset",
        str(lerobot_dir),
        "--policy",
        "dp",
        "--preset",
        "cpu_lowdim",
        "--out",
        str(run),
        "--max-train-steps",
        "2",
    ] + [a for s in sets for a in ("--set", s)]
    assert moedp(args) == 0
    converted = run / "dataset.hdf5"
    config = json.loads((run / "config.json").read_text())
    assert config["data"]["dataset"] == str(converted) and config["policy"]["encoder"]["lowdim"] == {
        "state": STATE_DIM
    }
    stamp = converted.stat().st_mtime_ns
    assert moedp(["train", "--resume", str(run)]) == 0
    assert converted.stat().st_mtime_ns == stamp  # reused, not converted again
    assert json.loads((run / "summary.json").read_text())["step"] == 3


def test_subtask_labels_from_a_per_frame_column(lerobot_dir, tmp_path):
    out = convert(lerobot_dir, tmp_path / "labelled.hdf5", cameras=[], subtask_column="subtask_index")
    with DemoFile(out) as f:
        assert f.subtask_names == ["subtask_0", "subtask_1", "subtask_2"]
        for e, n in enumerate(LENGTHS):
            assert f.subtask_labels(f"demo_{e}").tolist() == [subtask_of(t, n) for t in range(n)]
    out = convert(lerobot_dir, tmp_path / "tasks.hdf5", cameras=[], subtask_column="task_index")
    with DemoFile(out) as f:  # task_index takes its names from meta/tasks.parquet
        assert f.subtask_names == ["pick the cube", "push the cube"]
        assert f.subtask_labels("demo_1").tolist() == [1] * LENGTHS[1]
    with pytest.raises(DatasetError, match=r"feature 'next.subtask' not in 'features'"):
        convert(lerobot_dir, tmp_path / "x.hdf5", cameras=[], subtask_column="next.subtask")


TRAIN_SETS = [
    'policy.encoder.lowdim={"state": -1}',
    "optim.batch_size=4",
    "optim.max_steps=3",
    "optim.warmup_steps=1",
    "log.every_steps=1",
    "log.tensorboard=false",
    "policy.unet.down_dims=[8,16]",
    "policy.unet.step_embed_dim=8",
    "eval.every_epochs=0",
]


def _train(lerobot_dir, run, *sets):
    return [
        "train",
        "--dataset",
        str(lerobot_dir),
        "--policy",
        "moe_dp",
        "--preset",
        "cpu_lowdim",
        "--out",
        str(run),
        "--max-train-steps",
        "2",
    ] + [a for s in (*TRAIN_SETS, *sets) for a in ("--set", s)]


@pytest.mark.parametrize(
    "sets, message",
    [
        (
            ['policy.encoder.cameras=["front_image"]'],
            r"info\.json: policy.encoder.cameras key 'front_image' is not one of this dataset's cameras; it "
            r"offers top_image \(observation.images.top\), wrist_image \(observation.images.wrist\), state "
            r"\(observation.state\)",
        ),
        (
            ['policy.encoder.lowdim={"joints": -1}'],
            r"policy.encoder.lowdim key 'joints' is not one of this dataset's "
            r"low-dim features",
        ),
        (
            ['policy.encoder.lowdim={"state": 9}'],
            r"policy.encoder.lowdim\['state'\] is 9, feature 'observation.state' "
            r"has shape \[4\]",
        ),
        (["policy.action_dim=7"], r"policy.action_dim is 7, feature 'action' has shape \[3\]"),
        (["data.subtask_column=skill"], r"data.subtask_column 'skill' is not in 'features'"),
    ],
)
def test_keys_are_checked_before_the_conversion(lerobot_dir, tmp_path, sets, message):
    run = tmp_path / "run"
    with pytest.raises(SystemExit, match=message):
        moedp(_train(lerobot_dir, run, *sets))
    assert not run.exists()  # nothing converted, no run folder to block the next --out


def test_failed_start_leaves_no_run_folder(lerobot_dir, tmp_path):
    run = tmp_path / "run"
    try:
        import wandb  # noqa: F401

        pytest.skip("wandb is installed: its start would not fail here")
    except ImportError:
        pass
    with pytest.raises(SystemExit, match=r"log.wandb=true needs the wandb extra"):
        moedp(_train(lerobot_dir, run, "log.wandb=true"))
    assert not run.exists()
    assert moedp(_train(lerobot_dir, run)) == 0  # the same --out now starts


def test_train_on_subtask_labels_and_analyze(lerobot_dir, tmp_path, capsys):
    run = tmp_path / "run"
    assert (
        moedp(_train(lerobot_dir, run, "data.subtask_column=subtask_index", "policy.moe.num_experts=4")) == 0
    )
    config = json.loads((run / "config.json").read_text())
    assert config["policy"]["action_dim"] == ACTION_DIM  # from the data, without --set policy.action_dim
    capsys.readouterr()
    assert moedp(["analyze", "--run", str(run), "--timelines", "0"]) == 0
    analysis = json.loads((run / "analysis" / "analysis.json").read_text())
    assert analysis["subtask_names"] == ["subtask_0", "subtask_1", "subtask_2"] and analysis["warnings"] == []
    assert np.array(analysis["demos"]["co_occurrence"]).sum(0).tolist() == [
        sum(subtask_of(t, n) == k for n in LENGTHS for t in range(n)) for k in range(3)
    ]


def test_analyze_warns_when_there_is_one_subtask(lerobot_dir, tmp_path, capsys):
    run = tmp_path / "run"
    assert moedp(_train(lerobot_dir, run, "policy.moe.num_experts=4")) == 0
    capsys.readouterr()
    assert moedp(["analyze", "--run", str(run), "--timelines", "0"]) == 0
    out = capsys.readouterr().out
    assert (
        "moedp analyze: warning: " in out and "one subtask label ('episode'), so purity and NMI are 1" in out
    )


def test_subtask_column_on_an_hdf5_file_is_refused(tmp_path):
    from helpers import write_synthetic

    path = write_synthetic(tmp_path / "d.hdf5")
    with pytest.raises(
        SystemExit, match=r"data.subtask_column names a column of a LeRobot dataset; .*d\.hdf5 is not one"
    ):
        moedp(
            ["train", "--dataset", path, "--out", str(tmp_path / "run"), "--set", "data.subtask_column=skill"]
        )
    assert not (tmp_path / "run").exists()
