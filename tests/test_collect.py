"""`moedp collect` / `moedp replay` on a real robosuite task (table_cleanup, low-dim)."""

import h5py
import numpy as np
import pytest

from moedp.cli import main
from moedp.data.hdf5 import DemoFile
from moedp.demos.collect import CollectError, RandomStarts, collect, episode_seed
from moedp.demos.replay import replay

from helpers import write_excerpt

TASK = "table_cleanup"
EPISODES = 2


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("collect") / f"{TASK}.hdf5"
    stats = collect(TASK, EPISODES, out, workers=1, seed=0, progress=False)
    assert stats.successes == EPISODES and stats.attempts >= EPISODES
    return out


def test_episode_seeds_depend_on_seed_and_attempt_only():
    seeds = {episode_seed(s, i) for s in range(3) for i in range(50)}
    assert len(seeds) == 150 and episode_seed(0, 7) == episode_seed(0, 7)


@pytest.mark.slow
def test_schema(dataset):
    from moedp import sim

    task = sim.get_task(TASK)
    with DemoFile(dataset) as f:
        assert f.demos == [f"demo_{i}" for i in range(EPISODES)]
        assert f.subtask_names == list(task.subtask_names)
        env_args = f.env_args
        assert env_args["env_name"] == TASK and env_args["type"] == 1 and env_args["disturbance"] is None
        assert env_args["env_kwargs"]["task"] == TASK and env_args["observations"] == "lowdim"
        assert sorted(f.mask("train") + f.mask("valid")) == f.demos
        last = len(task.subtask_names) - 1
        for name in f.demos:
            demo = f.read_demo(name)
            steps = len(demo["actions"])
            assert demo["actions"].shape == (steps, 7) and demo["states"].ndim == 2
            assert set(demo["obs"]) == {"robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"}
            assert all(len(v) == steps for v in demo["obs"].values())
            np.testing.assert_array_equal(demo["dones"], np.arange(steps) == steps - 1)
            assert demo["rewards"][-1] == 1.0 and demo["rewards"][:-1].sum() == 0
            labels = demo["subtask"]
            assert labels[0] == 0 and labels[-1] == last and (np.diff(labels) >= 0).all()
            assert np.unique(labels).tolist() == list(range(last + 1))  # no subtask skipped
            for k, sub_name in enumerate(task.subtask_names[:-1]):
                np.testing.assert_array_equal(demo["subtask_term_signals"][sub_name], labels > k)
    with h5py.File(dataset, "r") as f:
        assert f["data"].attrs["total"] == sum(
            f[f"data/demo_{i}"].attrs["num_samples"] for i in range(EPISODES)
        )


@pytest.mark.slow
def test_same_seed_same_file_for_any_worker_count(dataset, tmp_path):
    out = tmp_path / "two_workers.hdf5"
    collect(TASK, EPISODES, out, workers=2, seed=0, progress=False)
    assert out.read_bytes() == dataset.read_bytes()  # byte-identical: actions, states, obs, masks
    assert sorted(p.name for p in tmp_path.iterdir()) == ["two_workers.hdf5"]


@pytest.mark.slow
def test_replay_matches_stored_obs(dataset):
    deviation = replay(dataset, 0)
    assert set(deviation) == {"robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"}
    assert max(deviation.values()) < 1e-9, deviation


@pytest.mark.slow
def test_replay_video(dataset, tmp_path):
    # a 12-step excerpt keeps the (software-rendered) video quick
    excerpt = tmp_path / "excerpt.hdf5"
    write_excerpt(dataset, excerpt, demo=1, steps=12)
    video = tmp_path / "replay.mp4"
    assert (
        main(
            ["replay", str(excerpt), "--demo", "0", "--video", str(video), "--size", "64", "--tolerance", "1"]
        )
        == 0
    )
    frames = np.stack(list(_video_frames(video)))
    assert frames.shape == (12, 64, 64, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["excerpt.hdf5", "replay.mp4"]


@pytest.mark.slow
def test_start_spread_records_from_a_random_gripper_start(dataset, tmp_path):
    out = tmp_path / "spread.hdf5"
    collect(TASK, EPISODES, out, workers=1, seed=0, progress=False, starts=RandomStarts(spread=0.2))
    with DemoFile(dataset) as f:
        home = f.read_demo(0, ["robot0_eef_pos"])["obs"]["robot0_eef_pos"][0]
    with DemoFile(out) as f:
        assert f.env_args["start_spread"] == 0.2
        starts = [f.read_demo(d, ["robot0_eef_pos"])["obs"]["robot0_eef_pos"][0] for d in f.demos]
        labels = [f.subtask_labels(d) for d in f.demos]
    # each demo starts somewhere else, within the spread, and is still a whole demo from its first subtask on
    assert all(0.01 < np.linalg.norm(start - home) < 0.2 * np.sqrt(3) for start in starts)
    assert np.linalg.norm(starts[0] - starts[1]) > 0.01
    assert all(label[0] == 0 and label[-1] == label.max() for label in labels)
    assert max(replay(out, 1).values()) < 1e-9  # the recorded states replay exactly


@pytest.mark.slow
def test_skill_starts_begin_a_demo_at_each_skill_from_a_random_start(tmp_path):
    from moedp import sim

    out = tmp_path / "skills.hdf5"
    stats = collect(
        TASK,
        EPISODES,
        out,
        workers=1,
        seed=0,
        progress=False,
        starts=RandomStarts(spread=0.2, skill_prob=1.0),
    )
    skills = len(sim.make_env(TASK).make_expert(0).skills)
    with DemoFile(out) as f:
        assert f.env_args["skill_starts"] == 1.0 and f.env_args["start_spread"] == 0.2
        demos = [f.read_demo(d, ["robot0_eef_pos"]) for d in f.demos]
        labels = [f.subtask_labels(d) for d in f.demos]
        continued = [f.continued(d) for d in f.demos]
    # every skill of every episode is a demo of its own (probability 1), in task order; all but an
    # episode's last go on unrecorded
    assert continued == ([True] * (skills - 1) + [False]) * EPISODES
    assert stats.successes == EPISODES and stats.demos == len(demos) == EPISODES * skills > EPISODES
    assert stats.steps == sum(len(d["actions"]) for d in demos)
    first = [label[0] for label in labels]
    assert first[0] == 0 and all(a < b for a, b in zip(first[: skills - 1], first[1:skills]))
    assert all(label[0] == label.min() and np.all(np.diff(label) >= 0) for label in labels)
    # ... and starts away from where the one before ended: the move there was not recorded
    for before, after in zip(demos[: skills - 1], demos[1:skills]):
        gap = np.linalg.norm(after["obs"]["robot0_eef_pos"][0] - before["obs"]["robot0_eef_pos"][-1])
        assert gap > 0.02
    assert max(replay(out, 1).values()) < 1e-9  # each demo replays from its own first state


@pytest.mark.slow
def test_starts_around_objects_begin_near_an_object_or_home(tmp_path):
    out = tmp_path / "objects.hdf5"
    collect(
        TASK,
        EPISODES,
        out,
        workers=1,
        seed=0,
        progress=False,
        starts=RandomStarts(spread=0.05, skill_prob=1.0, around="objects"),
    )
    with DemoFile(out) as f:
        assert f.env_args["start_around"] == "objects"
        firsts = [f.read_demo(d, ["robot0_eef_pos", "object"])["obs"] for d in f.demos]
    from moedp import sim
    from moedp.control.context import object_columns

    env = sim.make_env(TASK)
    fixtures = {fx.name: env.world.pos(fx.name)[:2] for fx in env.task.fixtures()}
    movables = object_columns(env.object_layout, env.world.movable_names, [])
    home = env.world.eef_pos[:2].copy()
    env.close()
    near = 0
    for obs in firsts:
        eef = obs["robot0_eef_pos"][0][:2]
        centres = [home, *fixtures.values(), *(obs["object"][0][m.pos][:2] for m in movables)]
        # within the +-5 cm box of one centre (objects as the demo starts: they had not moved since)
        assert min(np.abs(eef - c).max() for c in centres) <= 0.05 + 0.011
        near += np.abs(eef - home).max() > 0.06
    assert near >= 1  # some start away from home


@pytest.mark.slow
def test_random_skill_starts_never_record_past_the_last_subtask():
    """Opening the gripper for the move before the last skill once set the bowl down for good
    (attempt 48 of seed 0 on the machine that found it: a 100-episode collection then stopped on a
    demo labelled past the last subtask); such an attempt now does not count. Which attempt does
    it differs between machines (the controller's floating point), so this checks what must hold
    on every one: an attempt is rejected, or each of its stretches has steps and labels inside
    the task's subtasks."""
    from moedp import sim
    from moedp.demos.collect import run_episode

    env = sim.make_env("duck_place_bowl_transport", disturbance=None)
    try:
        last = len(env.task.subtask_names) - 1
        for attempt in (47, 48):
            stretches = run_episode(env, episode_seed(0, attempt), 700, RandomStarts(0.1, 0.5, "objects"))
            assert stretches is None or all(
                len(s["actions"]) >= 1 and 0 <= s["subtask"].min() and s["subtask"].max() <= last
                for s in stretches
            ), attempt
    finally:
        env.close()


def test_bad_options_write_nothing(tmp_path, capsys):
    out = tmp_path / "x.hdf5"
    with pytest.raises(CollectError, match="--task: .*no_such_task"):
        collect("no_such_task", 1, out, workers=1, progress=False)
    with pytest.raises(CollectError, match=r"--max-attempts \(1\) must be >= --episodes \(2\)"):
        collect(TASK, 2, out, max_attempts=1, progress=False)
    with pytest.raises(CollectError, match="--start-spread must be between 0 and 0.5 m, got 2.0"):
        collect(TASK, 1, out, progress=False, starts=RandomStarts(spread=2.0))
    with pytest.raises(CollectError, match="--skill-starts must be a probability between 0 and 1, got 1.5"):
        collect(TASK, 1, out, progress=False, starts=RandomStarts(spread=0.2, skill_prob=1.5))
    with pytest.raises(CollectError, match="--skill-starts and --start-around need --start-spread M"):
        collect(TASK, 1, out, progress=False, starts=RandomStarts(skill_prob=0.5))
    with pytest.raises(CollectError, match="--start-around 'table': expected one of"):
        collect(TASK, 1, out, progress=False, starts=RandomStarts(spread=0.1, around="table"))
    with pytest.raises(CollectError, match="--observations 'rgb'"):
        collect(TASK, 1, out, observations="rgb", progress=False)
    from helpers import exit_status

    status, err = exit_status(
        ["collect", "--task", "no_such_task", "--episodes", "1", "--out", str(out)], capsys
    )
    assert status == 2 and "--task no_such_task: no such task" in err
    assert list(tmp_path.iterdir()) == []


def test_replay_errors_name_the_file(tmp_path, capsys):
    bad = tmp_path / "bad.hdf5"
    bad.write_text("hello")
    from helpers import exit_status

    status, err = exit_status(["replay", str(bad)], capsys)
    assert status == 1 and f"moedp replay: error: {bad}: not an hdf5 file" in err


def _video_frames(path):
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    width, height = meta["size"]
    for raw in reader:
        yield np.frombuffer(raw, dtype=np.uint8).reshape(height, width, 3)
