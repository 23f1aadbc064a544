"""Running a sweep's cells as Ray Tune trials: on this machine (`ray.init` with one trial per
`cpus_per_trial` cores) or, when RAY_ADDRESS is set, on the Ray cluster it names.

Tune keeps the experiment's state in ROOT/sweeps/<name>/; the same command run again restores
it (`Tuner.restore`): finished trials stay finished, interrupted and failed ones start again,
and each cell continues its run folder where it stopped (moedp.sweep.cell). A trial that fails
is retried `retries` times, then recorded as failed in results.json, with its error.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import ray
from ray import train, tune

from moedp.atomic import atomic_path
from moedp.sweep import auto_moe
from moedp.sweep.auto_moe import AutoMoeSpec
from moedp.sweep.cell import CellError, run_cell
from moedp.sweep.grid import RESULTS_FILE, SPEC_FILE, SweepError, SweepSpec, cell_dir

# nothing large passes through Ray's object store: a small one spares a busy machine's memory
LOCAL_OBJECT_STORE_BYTES = 256 * 1024**2


def trial(config: dict) -> None:
    """One Tune trial: one cell of the grid."""
    import torch

    spec = SweepSpec(**json.loads(config["spec"]))
    torch.set_num_threads(spec.cpus_per_trial)
    success = run_cell(spec, config["task"], config["method"], config["seed"])
    train.report({f"success/{condition}": rate for condition, rate in success.items()})


def trial_name(t) -> str:
    c = t.config
    return f"{c['task']}-{c['method']}-seed{c['seed']}"


def connect(num_cpus: int | None) -> str:
    """Start Ray here, or join the cluster RAY_ADDRESS names; returns where the trials run."""
    address = os.environ.get("RAY_ADDRESS")
    if address:
        ray.init(address=address)
        return f"the Ray cluster at {address} ({int(ray.cluster_resources().get('CPU', 0))} CPUs)"
    cpus = num_cpus or os.cpu_count() or 1
    # Ray starts its workers at niceness +15: a trial then gets ~5 % of a core beside any other
    # process (measured: 23 -> 2.8 steps/s beside a training run and a test). Trials run at the
    # command's own niceness instead (`nice -n 5 moedp sweep ...` to yield); a cluster keeps its own.
    os.environ.setdefault("RAY_worker_niceness", "0")
    # "local": a Ray of our own, even where `ray start` has left one running (RAY_ADDRESS says to use that)
    ray.init(
        address="local", num_cpus=cpus, include_dashboard=False, object_store_memory=LOCAL_OBJECT_STORE_BYTES
    )
    return f"this machine ({cpus} CPUs)"


def write_spec(spec: SweepSpec | AutoMoeSpec) -> None:
    path = spec.experiment_dir / SPEC_FILE
    if path.is_file():
        before = json.loads(path.read_text())["data"]
        if before != spec.data:
            raise SweepError(
                f"--data {spec.data}: this sweep's runs were trained on {before}; give that --data"
            )
        return
    with atomic_path(path) as tmp:
        tmp.write_text(spec.to_json())


def build_tuner(spec: SweepSpec, retries: int) -> tuple[tune.Tuner, bool]:
    """(tuner, resumed): a new experiment, or the one this spec started before."""
    trainable = tune.with_resources(trial, {"cpu": spec.cpus_per_trial})
    path = str(spec.experiment_dir)
    if tune.Tuner.can_restore(path):
        return tune.Tuner.restore(path, trainable, resume_unfinished=True, restart_errored=True), True
    param_space = {
        "spec": spec.to_json(),
        "task": tune.grid_search(spec.tasks),
        "method": tune.grid_search(spec.methods),
        "seed": tune.grid_search(spec.seeds),
    }
    run_config = train.RunConfig(
        name=spec.name,
        storage_path=str(Path(spec.root) / "sweeps"),
        verbose=1,
        failure_config=train.FailureConfig(max_failures=retries),
    )
    # reusing a trial process for the next cell spares it starting Python and importing torch again
    tune_config = tune.TuneConfig(
        trial_name_creator=trial_name, trial_dirname_creator=trial_name, reuse_actors=True
    )
    return tune.Tuner(
        trainable, param_space=param_space, tune_config=tune_config, run_config=run_config
    ), False


def collect_missing_demos(spec: SweepSpec | AutoMoeSpec, workers: int) -> None:
    """Demos before trials: two trials of one task must not both collect its file."""
    from moedp.demos.collect import collect
    from moedp.policy.variants import DP
    from moedp.sweep.cell import stage
    from moedp.sweep.grid import dataset_path, observations_of
    from moedp.training.resolve import resolve_config

    for task in spec.tasks if isinstance(spec, SweepSpec) else [spec.task]:
        # what the preset's policies see (the same for every method): frames are stored for cameras
        cameras = resolve_config(spec.preset, task, DP, spec.sets).policy.encoder.cameras
        observations = observations_of(cameras)
        path = dataset_path(spec.data, task, observations)
        if not path.exists():
            try:
                with stage("collect"):
                    collect(task, spec.demos, path, observations=observations, workers=workers, seed=0)
            except CellError as err:
                raise SweepError(str(err)) from None


def run_sweep(
    spec: SweepSpec,
    retries: int = 1,
    num_cpus: int | None = None,
    collect_workers: int = 2,
    say: Callable[[str], None] = print,
) -> list[dict]:
    """Every cell of `spec` to done or failed, `say`ing where it starts; returns results.json's
    rows (also written)."""
    collect_missing_demos(spec, collect_workers)
    write_spec(spec)
    where = connect(num_cpus)
    try:
        tuner, resumed = build_tuner(spec, retries)
        say(
            f"{'resuming' if resumed else 'starting'} "
            f"{spec.experiment_dir} ({len(spec.cells())} cells) on {where}"
        )
        grid = tuner.fit()
        rows = [_row(spec, result) for result in grid]
    finally:
        ray.shutdown()
    rows.sort(key=lambda r: spec.cells().index((r["task"], r["method"], r["seed"])))
    write_results(spec, rows)
    return rows


def write_results(spec: SweepSpec | AutoMoeSpec, rows: list[dict]) -> None:
    with atomic_path(spec.experiment_dir / RESULTS_FILE) as tmp:
        tmp.write_text(json.dumps(rows, indent=1) + "\n")


def trial_error(result) -> str | None:
    """A failed trial's error: the cell's own one-line message, not Ray's traceback around it."""
    if result.error is None:
        return None
    lines = str(result.error).strip().splitlines() or [type(result.error).__name__]
    said = [x.partition("CellError: ")[2] for x in lines if "CellError: " in x]
    return said[-1] if said else lines[-1]


def _row(spec: SweepSpec, result) -> dict:
    c = result.config
    row = {
        "task": c["task"],
        "method": c["method"],
        "seed": c["seed"],
        "run": str(cell_dir(spec.root, c["task"], c["method"], c["seed"])),
    }
    if (error := trial_error(result)) is not None:
        return {**row, "status": "failed", "error": error}
    success = {k.partition("/")[2]: v for k, v in (result.metrics or {}).items() if k.startswith("success/")}
    if not success:  # stopped before it reported (Ctrl-C): the next run of the command continues it
        return {**row, "status": "unfinished"}
    return {**row, "status": "done", "success": success}


def auto_moe_trial(config: dict) -> None:
    """One Tune trial of --auto-moe: one MoE configuration, reported after every rung."""
    import torch

    spec = AutoMoeSpec(**json.loads(config["spec"]))
    torch.set_num_threads(spec.cpus_per_trial)
    choice = {name: config[name] for name in auto_moe.KEYS}
    run = spec.folder / train.get_context().get_trial_id()  # kept by Tune across a restore
    auto_moe.run_trial(spec, choice, run, lambda step, loss: train.report({"valid_loss": loss, "step": step}))


def run_auto_moe(
    spec: AutoMoeSpec,
    retries: int = 1,
    num_cpus: int | None = None,
    collect_workers: int = 2,
    scoring: auto_moe.Scoring = auto_moe.Scoring(),
    say: Callable[[str], None] = print,
) -> tuple[list[dict], Path | None]:
    """ASHA over spec's search space, then `scoring` of the shortlist, `say`ing where it starts;
    returns results.json's rows and the best.set written (None when every trial failed)."""
    from ray.tune.schedulers import ASHAScheduler

    collect_missing_demos(spec, collect_workers)
    write_spec(spec)
    where = connect(num_cpus)
    try:
        trainable = tune.with_resources(auto_moe_trial, {"cpu": spec.cpus_per_trial})
        path = str(spec.experiment_dir)
        resumed = tune.Tuner.can_restore(path)
        if resumed:
            tuner = tune.Tuner.restore(path, trainable, resume_unfinished=True, restart_errored=True)
        else:
            scheduler = ASHAScheduler(
                metric="valid_loss", mode="min", max_t=spec.rungs, grace_period=1, reduction_factor=2
            )
            tuner = tune.Tuner(
                trainable,
                param_space={"spec": spec.to_json(), **auto_moe.search_space()},
                tune_config=tune.TuneConfig(num_samples=spec.samples, scheduler=scheduler),
                run_config=train.RunConfig(
                    name=spec.name,
                    storage_path=str(Path(spec.root) / "sweeps"),
                    verbose=1,
                    failure_config=train.FailureConfig(max_failures=retries),
                ),
            )
        say(
            f"{'resuming' if resumed else 'starting'} {spec.experiment_dir} "
            f"({spec.samples} configurations of {spec.task}, ASHA on valid/loss) on {where}"
        )
        grid = tuner.fit()
        rows = [_auto_moe_row(spec, result) for result in grid]
    finally:
        ray.shutdown()
    write_results(spec, rows)
    try:
        best = auto_moe.choose(rows, scoring)
    except CellError as err:
        raise SweepError(f"scoring the shortlist: {err}") from None
    write_results(spec, rows)  # the scored rows now carry their success and purity
    return rows, None if best is None else auto_moe.write_best(spec, best)


def _auto_moe_row(spec: AutoMoeSpec, result) -> dict:
    config = {name: result.config[name] for name in auto_moe.KEYS}
    metrics = result.metrics or {}
    row = {"config": config, "run": str(spec.folder / metrics["trial_id"]) if "trial_id" in metrics else None}
    if (error := trial_error(result)) is not None:
        return {**row, "status": "failed", "error": error}
    rungs = int(metrics.get("training_iteration", 0))
    status = "done" if rungs >= spec.rungs else "stopped by ASHA" if rungs else "unfinished"
    return {
        **row,
        "status": status,
        "rungs": rungs,
        "step": metrics.get("step"),
        "valid_loss": metrics.get("valid_loss"),
    }
