"""`moedp sweep` on Ray Tune, locally, at toy size: real trainings and evaluations into ordinary
run folders (one task x two methods, analysed, ~50 s; the 2-task x 2-method x 2-seed grid and the report
reading it, slow), running the same command again, after a SIGKILL too, a failing cell recorded,
and bad options refused before Ray starts."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")

SRC = str(Path(__file__).resolve().parents[1] / "src")
TASKS, METHODS, SEEDS = ["pick_two_cubes", "table_cleanup"], ["moe_dp", "dp"], ["0", "1"]
TOY_NET = [
    "--set",
    "optim.batch_size=8",
    "--set",
    "optim.warmup_steps=1",
    "--set",
    "policy.unet.down_dims=[8,16]",
    "--set",
    "policy.unet.step_embed_dim=8",
]
TOY_EVAL = [
    "--demos",
    "1",
    "--episodes",
    "1",
    "--condition",
    "nominal",
    "--max-episode-steps",
    "8",
    "--retries",
    "0",
]
TOY_TRAIN = [*TOY_NET, "--max-train-steps", "3", "--set", "optim.max_steps=6", "--set", "log.every_steps=1"]
LOCAL = ["--num-cpus", "2"]
TOY = [*TOY_EVAL, *TOY_TRAIN, *LOCAL]


def sweep(root: Path, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    base = {
        k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"
    }  # a local sweep unless a test names a cluster
    env = {
        **base,
        "PYTHONPATH": SRC,
        "OMP_NUM_THREADS": "1",
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        **(env or {}),
    }
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "moedp",
            "sweep",
            "--root",
            str(root / "runs"),
            "--data",
            str(root / "data"),
            *args,
        ],
        capture_output=True,
        text=True,
        env=env,
        cwd=root,
        timeout=600,
    )


def grid_args(*extra: str) -> list[str]:
    return ["--tasks", *TASKS, "--methods", *METHODS, "--seeds", *SEEDS, *TOY, *extra]


def results(root: Path) -> list[dict]:
    [path] = (root / "runs" / "sweeps").glob("*/results.json")
    return json.loads(path.read_text())


def test_a_small_sweep_trains_and_evaluates_each_cell_in_its_run_folder(tmp_path):
    proc = sweep(tmp_path, "--tasks", "table_cleanup", "--methods", "moe_dp", "dp", "--analyze", *TOY)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "starting" in proc.stdout and "2 of 2 cells done" in proc.stdout
    for row in results(tmp_path):
        run = tmp_path / "runs" / "table_cleanup" / row["method"] / "seed0"
        assert row["status"] == "done" and row["run"] == str(run)
        # --analyze: the MoE run's skill decomposition and skill map; DP has no router to analyse
        analysed = (run / "analysis" / "analysis.json").is_file() and (run / "skill_map.json").is_file()
        assert analysed == (row["method"] == "moe_dp")
        assert json.loads((run / "config.json").read_text())["method"] == row["method"]
        assert json.loads((run / "summary.json").read_text())["step"] == 3
        evaluation = json.loads((run / "eval" / "final" / "eval.json").read_text())
        assert evaluation["summary"]["nominal"]["success_rate"] == row["success"]["nominal"]


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    proc = sweep(root, *grid_args())
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return root, proc


@pytest.mark.slow
def test_a_grid_runs_every_cell_as_a_real_run_folder_that_the_report_reads(grid):
    root, proc = grid
    assert "on this machine (2 CPUs)" in proc.stdout and "8 of 8 cells done" in proc.stdout
    rows = results(root)
    assert [(r["task"], r["method"], str(r["seed"])) for r in rows] == [
        (t, m, s) for t in TASKS for m in METHODS for s in SEEDS
    ]
    for row in rows:
        run = root / "runs" / row["task"] / row["method"] / f"seed{row['seed']}"
        assert row["status"] == "done" and row["run"] == str(run) and set(row["success"]) == {"nominal"}
        config = json.loads((run / "config.json").read_text())
        assert (config["method"], config["seed"], config["task"]) == (row["method"], row["seed"], row["task"])
        assert (config["policy"]["moe"] is None) == (row["method"] == "dp")
        assert json.loads((run / "summary.json").read_text())["step"] == 3
        evaluation = json.loads((run / "eval" / "final" / "eval.json").read_text())
        assert evaluation["summary"]["nominal"]["episodes"] == 1
        assert evaluation["summary"]["nominal"]["success_rate"] == row["success"]["nominal"]
    assert (root / "data" / "table_cleanup.hdf5").is_file()  # collected before the trials
    env = {**os.environ, "PYTHONPATH": SRC}
    report = subprocess.run(
        [sys.executable, "-m", "moedp", "report", str(root / "runs"), "--out", str(root / "results.md")],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert report.returncode == 0, report.stderr
    page = (root / "results.md").read_text()
    assert "pick_two_cubes" in page and "table_cleanup" in page


@pytest.mark.slow
def test_the_same_command_again_resumes_and_a_failing_cell_is_recorded(grid):
    root, _ = grid
    runs = root / "runs"
    metrics = {p: p.read_text() for p in runs.glob("*/*/seed*/metrics.jsonl")}
    again = sweep(root, *grid_args())
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "resuming" in again.stdout and "8 of 8 cells done" in again.stdout
    assert {p: p.read_text() for p in metrics} == metrics  # nothing trained again

    # another sweep over the same root shares its cells; one whose weights are damaged fails,
    # is recorded with its error, and the others are still done
    broken = runs / "table_cleanup" / "dp" / "seed0"
    (broken / "checkpoints" / "latest" / "policy" / "model.safetensors").write_bytes(b"not weights")
    for name in ("eval.json", "routing.npz"):
        (broken / "eval" / "final" / name).unlink()
    proc = sweep(root, *grid_args("--seeds", "0"))
    assert proc.returncode == 1
    assert "3 of 4 cells done" in proc.stdout and "run the same command again" in proc.stdout
    [failed] = [r for r in results_of(proc) if r["status"] == "failed"]
    assert (failed["task"], failed["method"], failed["seed"]) == ("table_cleanup", "dp", 0)
    assert "moedp eval" in failed["error"] and "model.safetensors" in failed["error"]


def results_of(proc: subprocess.CompletedProcess) -> list[dict]:
    path = proc.stdout.strip().splitlines()[-2].rpartition("results in ")[2]
    return json.loads(Path(path).read_text())


@pytest.mark.parametrize(
    "args, message",
    [
        (["--tasks", "no_such_task"], "--tasks no_such_task: unknown task"),
        (
            ["--tasks", "table_cleanup", "--methods", "moe_dp", "moe_dp"],
            "--methods: moe_dp moe_dp names a value twice",
        ),
        (["--tasks", "table_cleanup", "--methods", "lstm"], "--methods lstm: expected one of moe_dp, dp"),
        (["--tasks", "table_cleanup", "--set", "optim.lr=fast"], "--set optim.lr"),
        (
            ["--tasks", "table_cleanup", "--methods", "dp", "--set", "policy.moe.top_k=1"],
            "this policy has no MoE layer",
        ),
        (["--tasks", "table_cleanup", "--condition", "sideways"], "--condition"),
        (["--tasks", "table_cleanup", "--episodes", "0"], "--episodes: must be > 0"),
    ],
)
def test_bad_options_are_one_line_errors_before_anything_starts(tmp_path, args, message):
    proc = sweep(tmp_path, *args)
    assert proc.returncode == 2  # usage errors, all of them (moedp.cli: 2 usage, 1 failure)
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "runs").exists() and not (tmp_path / "data").exists()


def test_num_cpus_is_refused_on_a_cluster(tmp_path):
    proc = sweep(tmp_path, "--tasks", "table_cleanup", "--num-cpus", "2", env={"RAY_ADDRESS": "127.0.0.1:1"})
    assert (
        proc.returncode == 2 and "--num-cpus 2: the cluster at RAY_ADDRESS has its own cores" in proc.stderr
    )


def test_a_root_whose_run_was_trained_otherwise_is_refused(tmp_path):
    run = tmp_path / "runs" / "table_cleanup" / "dp" / "seed0"
    env = {**os.environ, "PYTHONPATH": SRC}
    code = (
        "import json, sys; from moedp.sweep.grid import SweepSpec; s = SweepSpec(tasks=['table_cleanup'], "
        "methods=['dp'], seeds=[0], root=sys.argv[1], data=sys.argv[1]); "
        "print(json.dumps(s.train_config('table_cleanup', 'dp', 0)))"
    )
    made = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "runs")], capture_output=True, text=True, env=env
    )
    config = json.loads(made.stdout)
    preset_lr, config["optim"]["lr"] = config["optim"]["lr"], 1.0
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(config))
    proc = sweep(tmp_path, "--tasks", "table_cleanup", "--methods", "dp")
    assert (
        proc.returncode == 2
        and f"was trained otherwise (optim.lr: 1.0 here, {preset_lr} in the sweep)" in proc.stderr
    )
    assert not (tmp_path / "data").exists()


@pytest.mark.slow
def test_a_run_from_before_a_config_field_existed_still_counts_as_the_sweeps(tmp_path):
    from moedp.sweep.grid import SweepError, SweepSpec

    spec = SweepSpec(
        tasks=["table_cleanup"], methods=["moe_dp"], seeds=[0], root=str(tmp_path), data=str(tmp_path)
    )
    config = spec.train_config("table_cleanup", "moe_dp", 0)
    del config["adaptive"]  # config.json of a run trained before adaptive.* existed
    run = tmp_path / "table_cleanup" / "moe_dp" / "seed0"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(config))
    spec.check_existing_runs()
    config["optim"]["lr"] = 1.0
    (run / "config.json").write_text(json.dumps(config))
    with pytest.raises(SweepError, match="was trained otherwise .optim.lr: 1.0 here"):
        spec.check_existing_runs()


def test_a_run_trained_with_precision_auto_counts_as_the_sweeps(tmp_path):
    """cpu_image's precision is auto, and config.json records what auto chose (bf16 or fp32): that
    run is the sweep's own, one trained in the other precision is not."""
    from moedp.policy.precision import default_device, resolve_precision
    from moedp.sweep.grid import SweepError, SweepSpec

    spec = SweepSpec(
        tasks=["pick_two_cubes"],
        methods=["dp"],
        seeds=[0],
        root=str(tmp_path),
        data=str(tmp_path),
        preset="cpu_image",
    )
    config = spec.train_config("pick_two_cubes", "dp", 0)
    chosen = resolve_precision("auto", default_device())[0]
    config["precision"] = chosen  # as the trainer writes it
    run = tmp_path / "pick_two_cubes" / "dp" / "seed0"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(config))
    spec.check_existing_runs()
    other = {"bf16": "fp32", "fp32": "bf16"}[chosen]
    config["precision"] = other
    (run / "config.json").write_text(json.dumps(config))
    with pytest.raises(SweepError, match=f"precision: '{other}' here, '{chosen}' in the sweep"):
        spec.check_existing_runs()


def test_a_sweep_killed_mid_training_resumes_where_it_stopped(tmp_path):
    args = [
        "--tasks",
        "table_cleanup",
        "--methods",
        "dp",
        *TOY_EVAL,
        *LOCAL,
        *TOY_NET,
        "--max-train-steps",
        "300",
        "--set",
        "log.every_steps=10",
        "--set",
        "log.checkpoint_every_steps=20",
        "--set",
        "log.checkpoint_min_seconds=0",
    ]
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env.update(PYTHONPATH=SRC, OMP_NUM_THREADS="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    command = [
        sys.executable,
        "-m",
        "moedp",
        "sweep",
        "--root",
        str(tmp_path / "runs"),
        "--data",
        str(tmp_path / "data"),
        *args,
    ]
    run = tmp_path / "runs" / "table_cleanup" / "dp" / "seed0"
    # its own session: the SIGKILL takes the driver and the Ray processes it started, as a lost machine would
    process = subprocess.Popen(
        command,
        env=env,
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 240
        while not (run / "summary.json").is_file() and time.monotonic() < deadline and process.poll() is None:
            time.sleep(0.5)
        assert (run / "summary.json").is_file(), "no checkpoint within 240 s"
    finally:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()
    at_kill = json.loads((run / "summary.json").read_text())["step"]
    assert at_kill < 300
    kept = [
        line
        for line in (run / "metrics.jsonl").read_text().splitlines()
        if json.loads(line).get("step", 0) <= at_kill
    ]

    again = sweep(tmp_path, *args)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "resuming" in again.stdout and "1 of 1 cells done" in again.stdout
    lines = (run / "metrics.jsonl").read_text().splitlines()
    steps = [json.loads(line)["step"] for line in lines if "step" in json.loads(line)]
    assert lines[: len(kept)] == kept  # continued from its checkpoint, not trained again
    assert steps[-1] == 300 and len(steps) == len(set(steps))
    assert json.loads((run / "summary.json").read_text())["step"] == 300


@pytest.mark.slow
def test_the_cluster_form_runs_the_same_command_on_a_ray_cluster(tmp_path):
    """`ray start --head`, then RAY_ADDRESS: the trials run on that cluster's cores."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ray_cli = Path(sys.executable).with_name("ray")
    head = subprocess.Popen(
        [
            str(ray_cli),
            "start",
            "--head",
            "--block",
            "--node-ip-address",
            "127.0.0.1",
            "--port",
            str(port),
            "--num-cpus",
            "2",
            "--include-dashboard",
            "false",
            "--disable-usage-stats",
        ],
        env={**os.environ, "PYTHONPATH": SRC, "OMP_NUM_THREADS": "1"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        proc = None
        for _ in range(3):  # the head takes a few seconds to accept drivers
            time.sleep(5)
            proc = sweep(
                tmp_path,
                "--tasks",
                "table_cleanup",
                "--methods",
                "dp",
                *TOY_EVAL,
                *TOY_TRAIN,
                env={"RAY_ADDRESS": f"127.0.0.1:{port}"},
            )
            if "on the Ray cluster at" in proc.stdout:
                break
    finally:
        os.killpg(head.pid, signal.SIGKILL)  # the head and the processes it started: ours alone
        head.wait()
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert (
        f"on the Ray cluster at 127.0.0.1:{port} (2 CPUs)" in proc.stdout
        and "1 of 1 cells done" in proc.stdout
    )
    assert (tmp_path / "runs" / "table_cleanup" / "dp" / "seed0" / "eval" / "final" / "eval.json").is_file()


@pytest.mark.slow
def test_auto_moe_chooses_moe_settings_by_asha_and_train_takes_the_file(tmp_path):
    proc = sweep(
        tmp_path,
        "--auto-moe",
        "--tasks",
        "table_cleanup",
        "--demos",
        "3",
        "--samples",
        "4",
        "--rung-steps",
        "20",
        "--rungs",
        "3",
        *LOCAL,
        "--retries",
        "0",
        *TOY_NET,
        "--set",
        "optim.batch_size=64",
        "--set",
        "data.valid_fraction=0.34",
        "--set",
        "log.every_steps=5",
        "--score-top",
        "2",
        "--episodes",
        "1",
        "--condition",
        "nominal",
        "--max-episode-steps",
        "8",
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    [path] = (tmp_path / "runs" / "sweeps").glob("auto-moe-*/results.json")
    rows = json.loads(path.read_text())
    assert len(rows) == 4 and {r["status"] for r in rows} <= {"done", "stopped by ASHA"}
    for row in rows:  # each configuration is a real MoE-DP run folder, trained with its settings
        config = json.loads((Path(row["run"]) / "config.json").read_text())
        assert {k: config["policy"]["moe"][k] for k in row["config"]} == row["config"]
        assert config["policy"]["moe"]["top_k"] <= config["policy"]["moe"]["num_experts"]
        valid = [
            json.loads(x)
            for x in (Path(row["run"]) / "metrics.jsonl").read_text().splitlines()
            if "valid/loss" in x
        ]
        assert (valid[-1]["step"], valid[-1]["valid/loss"]) == (row["step"], row["valid_loss"])
        assert row["rungs"] == 3 or row["status"] == "stopped by ASHA"
    longest = sorted(
        (r for r in rows if r["rungs"] == max(r["rungs"] for r in rows)), key=lambda r: r["valid_loss"]
    )
    # the two lowest losses were scored in closed loop: a real evaluation and analysis of their weights
    scored = [r for r in rows if "success" in r]
    assert {r["run"] for r in scored} == {r["run"] for r in longest[:2]}
    for row in scored:
        evaluation = json.loads((Path(row["run"]) / "eval" / "auto_moe" / "eval.json").read_text())
        assert row["success"] == {"nominal": evaluation["summary"]["nominal"]["success_rate"]}
        analysis = json.loads((Path(row["run"]) / "analysis" / "analysis.json").read_text())
        assert row["purity"] == analysis["demos"]["purity"] and 0 < row["purity"] <= 1
    best = max(
        longest[:2],
        key=lambda r: (next(s for s in scored if s["run"] == r["run"])["mean_success"], -r["valid_loss"]),
    )
    chosen = tmp_path / "runs" / "auto_moe" / "table_cleanup" / "best.set"
    assert [x for x in chosen.read_text().splitlines() if not x.startswith("#")] == [
        f"policy.moe.{k}={v}" for k, v in best["config"].items()
    ]
    assert "# closed loop: nominal" in chosen.read_text()
    # the report counts the trials as the search's cost, with its choice, and makes none a row of its own
    from moedp.report.automoe import read_automoe

    found = read_automoe([tmp_path / "runs"])
    assert not found.fixed and not found.adaptive and found.searches["table_cleanup"].trials == 4
    assert found.searches["table_cleanup"].chosen == [
        f"policy.moe.{k}={v}" for k, v in best["config"].items()
    ]
    assert found.searches["table_cleanup"].scoring_seconds > 0

    env = {**os.environ, "PYTHONPATH": SRC, "OMP_NUM_THREADS": "1"}
    train = subprocess.run(
        [
            sys.executable,
            "-m",
            "moedp",
            "train",
            "--task",
            "table_cleanup",
            "--dataset",
            str(tmp_path / "data" / "table_cleanup.hdf5"),
            "--set-file",
            str(chosen),
            *TOY_NET,
            "--max-train-steps",
            "1",
            "--out",
            str(tmp_path / "chosen"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert train.returncode == 0, train.stderr[-2000:]
    moe = json.loads((tmp_path / "chosen" / "config.json").read_text())["policy"]["moe"]
    assert {k: moe[k] for k in best["config"]} == best["config"]


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["--auto-moe", "--tasks", "table_cleanup", "pick_two_cubes"],
            "--auto-moe searches one task with one seed",
        ),
        (
            ["--auto-moe", "--tasks", "table_cleanup", "--methods", "dp"],
            "--methods does not go with --auto-moe",
        ),
        (
            ["--auto-moe", "--tasks", "table_cleanup", "--set", "policy.moe.top_k=2"],
            "--set policy.moe.top_k=2: --auto-moe searches policy.moe.num_experts",
        ),
    ],
)
def test_bad_auto_moe_options_are_one_line_errors(tmp_path, args, message):
    proc = sweep(tmp_path, *args)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "runs").exists()


def test_train_set_file_errors_name_the_file(tmp_path):
    env = {**os.environ, "PYTHONPATH": SRC}
    bad = tmp_path / "bad.set"
    bad.write_text("# a comment\npolicy.moe.top_k 2\n")
    for path, message in (
        (tmp_path / "none.set", "none.set: No such file or directory"),
        (bad, "expected KEY=VALUE lines, got 'policy.moe.top_k 2'"),
    ):
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "moedp",
                "train",
                "--task",
                "table_cleanup",
                "--set-file",
                str(path),
                "--out",
                str(tmp_path / "run"),
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
        assert proc.returncode == 2 and message in proc.stderr and not (tmp_path / "run").exists()


NICENESS_CHILD = """
import os, ray
from moedp.sweep.tune import connect
os.nice(3)  # as `nice -n 3 moedp sweep ...`
connect(1)
print(os.nice(0), ray.get(ray.remote(lambda: os.nice(0)).remote()))
ray.shutdown()
"""


def test_local_trials_run_at_the_commands_niceness_not_rays():
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "RAY_worker_niceness")}
    out = subprocess.run(
        [sys.executable, "-c", NICENESS_CHILD],
        capture_output=True,
        text=True,
        timeout=120,
        env={**env, "PYTHONPATH": SRC},
    )
    assert out.returncode == 0, out.stderr
    driver, worker = out.stdout.split()[-2:]
    assert int(worker) == int(driver) >= 3  # Ray's own default would put the worker 15 above the driver


@pytest.mark.slow
def test_an_image_preset_sweep_collects_its_demos_with_camera_frames(tmp_path):
    """The grid's demos follow what its policies see: cpu_image collects <task>_image.hdf5 with frames."""
    import h5py

    from moedp.sweep.grid import SweepSpec
    from moedp.sweep.tune import collect_missing_demos

    spec = SweepSpec(
        tasks=["pick_two_cubes"],
        methods=["dp"],
        seeds=[0],
        root=str(tmp_path / "runs"),
        data=str(tmp_path / "data"),
        demos=1,
        preset="cpu_image",
    )
    collect_missing_demos(spec, workers=1)
    assert sorted(p.name for p in (tmp_path / "data").iterdir()) == ["pick_two_cubes_image.hdf5"]
    with h5py.File(tmp_path / "data" / "pick_two_cubes_image.hdf5") as f:
        frames = f["data/demo_0/obs/agentview_image"]
        assert frames.dtype == "uint8" and frames.shape[1:] == (84, 84, 3)
