"""One cell of a sweep, start to finish: train (or resume) its run, evaluate its last weights,
analyse it when asked. Each stage calls the library function behind the `moedp` command a user
would type (training.train, evaluation.evaluate_run, analysis.analyze) and is skipped when its
output exists, so a cell run again after a kill continues exactly where it stopped (training by
resuming its run). Ray-free: moedp.sweep.tune runs this inside a Tune trial.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path

from moedp.errors import MoedpError
from moedp.run_folder import LATEST, RunFolder, is_moe_run
from moedp.sweep.grid import SweepSpec, base_method, cell_dir, dataset_path, final_eval_dir, observations_of


class CellError(MoedpError, RuntimeError):
    """A stage of a cell that failed; the message names the stage's command and the library's error."""


@contextlib.contextmanager
def stage(command: str, also: tuple[type[BaseException], ...] = ()) -> Iterator[None]:
    """A library error inside (or one of `also`) becomes a CellError naming the command that
    redoes the stage."""
    try:
        yield
    except CellError:
        raise
    except (MoedpError, OSError, *also) as err:
        raise CellError(f"`moedp {command}` failed: {err}") from None


def training_done(run: Path, max_train_steps: int | None) -> bool:
    summary = RunFolder(run).summary_path
    if not summary.is_file():
        return False
    progress = json.loads(summary.read_text())
    return progress["step"] >= min(progress["total_steps"], max_train_steps or progress["total_steps"])


def train_run(
    run: Path,
    preset: str,
    task: str,
    method: str,
    seed: int,
    sets: list[str],
    data: str | Path,
    until_step: int | None,
) -> None:
    """Train the run folder `run` up to `until_step` steps: a new run of (preset, task, method,
    seed, sets) on data/<task>.hdf5, or the run there resumed, which the seed and sets may only
    repeat (a resumed run continues as configured)."""
    from moedp.training import TrainingInterrupted, resolve_config, train
    from moedp.training.config import overridden_values

    folder = RunFolder(run)
    with stage("train", also=(TrainingInterrupted,)):
        if folder.config_path.is_file():
            config = folder.config()
            changed = [f"seed: {config.seed} -> {seed}"] if seed != config.seed else []
            changed += overridden_values(config, sets)
            if changed:
                raise CellError(
                    f"`moedp train` failed: {run}: the cell would change the run's config "
                    f"({'; '.join(changed)})"
                )
            train(config, run, resume=True, until_step=until_step)
        else:
            config = resolve_config(preset, task, method, sets, seed=seed)
            demos = dataset_path(data, task, observations_of(config.policy.encoder.cameras))
            config.data.dataset = str(Path(demos).expanduser().absolute())
            train(config, run, until_step=until_step)


def evaluate_latest(
    run: Path,
    out: Path,
    episodes: int,
    conditions: str,
    workers: int,
    threads: int,
    max_episode_steps: int | None,
) -> None:
    """Evaluate the run's latest weights into `out` (eval.json + routing.npz)."""
    import torch

    from moedp.evaluation import evaluate_run
    from moedp.policy.precision import default_device

    torch.set_num_threads(threads)
    with stage("eval"):
        evaluate_run(
            run,
            checkpoint=LATEST,
            episodes=episodes,
            conditions=conditions,
            workers=workers,
            max_episode_steps=max_episode_steps,
            out=out,
            device=default_device(),
        )


def analyze_run(run: Path, **options) -> None:
    """The run's skill analysis and skill map (moedp.analysis.analyze's options); on one torch
    thread, as `moedp analyze` runs it."""
    import torch

    from moedp.analysis.analyze import analyze

    torch.set_num_threads(1)
    with stage("analyze"):
        analyze(run, **options)


def train(spec: SweepSpec, task: str, method: str, seed: int, run: Path) -> None:
    train_run(
        run,
        spec.preset,
        task,
        base_method(method),
        seed,
        spec.train_overrides(method),
        spec.data,
        spec.max_train_steps,
    )


def evaluate(spec: SweepSpec, run: Path) -> None:
    evaluate_latest(
        run,
        final_eval_dir(run),
        spec.episodes,
        spec.conditions,
        workers=spec.cpus_per_trial,
        threads=spec.cpus_per_trial,
        max_episode_steps=spec.max_episode_steps,
    )


def analyze(spec: SweepSpec, run: Path) -> None:
    folder = RunFolder(run)
    if not (folder.analysis_dir / "analysis.json").is_file() or not folder.skill_map_path.is_file():
        analyze_run(run, workers=spec.cpus_per_trial, overwrite=True)


def run_cell(spec: SweepSpec, task: str, method: str, seed: int) -> dict:
    """Bring one cell to done; returns its final evaluation's success rate per condition."""
    run = cell_dir(spec.root, task, method, seed)
    if not training_done(run, spec.max_train_steps):
        train(spec, task, method, seed, run)
    eval_file = final_eval_dir(run) / "eval.json"
    if not eval_file.is_file():
        evaluate(spec, run)
    if spec.analyze and is_moe_run(RunFolder(run).read_config()):
        analyze(spec, run)
    summary = json.loads(eval_file.read_text())["summary"]
    return {condition: float(s["success_rate"]) for condition, s in summary.items()}
