"""One cell of a sweep, start to finish: train (or resume) its run, evaluate its last weights,
analyse it when asked. Each stage runs the `moedp` command a user would type and is skipped when
its output exists, so a cell run again after a kill continues exactly where it stopped (training
by `moedp train --resume`). Ray-free: moedp.sweep.tune runs this inside a Tune trial.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
from pathlib import Path

from moedp.errors import MoedpError
from moedp.run_folder import LATEST, RunFolder, is_moe_run
from moedp.sweep.grid import SweepSpec, base_method, cell_dir, dataset_path, final_eval_dir


class CellError(MoedpError, RuntimeError):
    """A stage of a cell that failed; the message names the command and its last words."""


class _Tee(io.StringIO):
    """Keeps what a command prints (its error line) and passes it on to the trial's log."""

    def __init__(self, stream):
        super().__init__()
        self.stream = stream

    def write(self, text: str) -> int:
        self.stream.write(text)
        return super().write(text)

    def flush(self) -> None:
        self.stream.flush()


def moedp(argv: list[str]) -> None:
    """Run one `moedp` command in this process; a non-zero exit becomes a CellError that says
    which command failed and why (the command's own one-line error where it gave one)."""
    from moedp.cli import main

    out, err = _Tee(sys.stdout), _Tee(sys.stderr)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 1
        if not isinstance(exit_.code, int) and exit_.code is not None:
            err.write(f"{exit_.code}\n")
    if code:
        said = [line for line in (out.getvalue() + err.getvalue()).splitlines() if "error" in line.lower() or
                line.startswith("moedp ")]
        raise CellError(f"`moedp {argv[0]}` failed: {said[-1] if said else f'exit status {code}'}")


def training_done(run: Path, max_train_steps: int | None) -> bool:
    summary = RunFolder(run).summary_path
    if not summary.is_file():
        return False
    progress = json.loads(summary.read_text())
    return progress["step"] >= min(progress["total_steps"], max_train_steps or progress["total_steps"])


def train(spec: SweepSpec, task: str, method: str, seed: int, run: Path) -> None:
    sets = [a for s in spec.train_overrides(method) for a in ("--set", s)]
    until = ["--max-train-steps", str(spec.max_train_steps)] if spec.max_train_steps else []
    if RunFolder(run).config_path.is_file():
        # the cell's --seed and --set go along: `train --resume` refuses a run they would change
        moedp(["train", "--resume", str(run), "--seed", str(seed), *sets, *until])
    else:
        moedp(["train", "--task", task, "--dataset", str(dataset_path(spec.data, task)), "--policy", base_method(method),
               "--preset", spec.preset, "--seed", str(seed), "--out", str(run), *sets, *until])


def evaluate(spec: SweepSpec, run: Path) -> None:
    steps = ["--max-episode-steps", str(spec.max_episode_steps)] if spec.max_episode_steps else []
    moedp(["eval", "--run", str(run), "--checkpoint", LATEST, "--out", str(final_eval_dir(run)),
           "--episodes", str(spec.episodes), "--condition", spec.conditions, "--workers", str(spec.cpus_per_trial),
           "--threads", str(spec.cpus_per_trial), *steps])


def analyze(spec: SweepSpec, run: Path) -> None:
    folder = RunFolder(run)
    if not (folder.analysis_dir / "analysis.json").is_file() or not folder.skill_map_path.is_file():
        moedp(["analyze", "--run", str(run), "--workers", str(spec.cpus_per_trial), "--overwrite"])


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
