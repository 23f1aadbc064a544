"""Exporting finished runs for committing (`moedp export`): every run folder below ROOT gives its
small JSON files (config, summary, metrics, evaluations, control, analysis) to the same place
below TO, with its final EMA weights in float16 (RUN/checkpoints/latest/policy, ~1-2 MB), never
the training checkpoints (optimiser state, full-precision copies). Runs still training or not yet
evaluated are skipped: the tables need their final cell. An --auto-moe trial (ASHA may stop it
early) gives its small files and its search's choice (best.set), no weights. `weight_seeds` keeps
the weights of those seeds' runs only: an image policy's are ~15 MB a run.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path

from moedp.evaluation.records import EVAL_FILE
from moedp.report.runs import read_run
from moedp.run_folder import CONTROL_FILE, LATEST, SKILL_MAP_FILE, SUMMARY_FILE, RunFolder
from moedp.sweep.auto_moe import BEST_FILE, is_trial
from moedp.sweep.grid import final_eval_dir

ANALYSIS_FILE = "analysis.json"  # moedp analyze's summary, in RUN/analysis/


@dataclass
class Export:
    root: Path
    to: Path
    copied: int = 0  # files copied
    weights: int = 0  # runs below TO that hold their float16 weights
    skipped: int = 0  # runs left out: still training or not evaluated yet

    @property
    def summary(self) -> str:
        return (
            f"copied {self.copied} files from {self.root} to {self.to}; "
            f"{self.weights} runs there have kept weights"
        )


def exported_files(folder: RunFolder) -> list[Path]:
    """The run's files a results folder keeps: what `moedp report` and `moedp compare` read."""
    candidates = [
        folder.config_path,
        folder.summary_path,
        folder.metrics_path,
        *folder.eval_root.glob(f"*/{EVAL_FILE}"),
        *folder.control_root.glob(f"*/{CONTROL_FILE}"),
        *folder.control_root.glob(f"*/{EVAL_FILE}"),
        folder.analysis_dir / ANALYSIS_FILE,
        folder.analysis_dir / SKILL_MAP_FILE,
    ]
    return [path for path in candidates if path.is_file()]


def save_half_weights(run: str | Path, out: str | Path) -> None:
    """The run's latest EMA policy, saved to `out` as float16 (half the size; `from_pretrained`
    casts back to the model's float32 when loading)."""
    from moedp.policy import DiffusionPolicy

    DiffusionPolicy.from_pretrained(RunFolder(run).resolve_checkpoint(LATEST)[1]).save_pretrained(
        out, half=True
    )


def keep_weights(run: Path, dst: Path) -> bool:
    """The run's final EMA weights as float16 in the exported run `dst`, so that evaluation,
    control and analysis run on them later without retraining; False where the run has none
    (runs before 2026-12-18). Weights already exported are kept as they are."""
    src, out = (RunFolder(folder).checkpoint(LATEST) / "policy" for folder in (run, dst))
    if out.is_dir() or not src.is_dir():
        return out.is_dir()
    save_half_weights(run, out)
    return True


def export_runs(
    root: str | Path,
    to: str | Path,
    say: Callable[[str], None] = print,
    weight_seeds: Collection[int] | None = None,
) -> Export:
    """Export every finished run folder below `root` to `to`, keeping the layout; `say` gets one
    line per run skipped and why. Weights go with every run, or with the runs of `weight_seeds`."""
    root, to = Path(root), Path(to)
    done = Export(root, to)
    for marker in sorted(root.rglob(SUMMARY_FILE)):  # a run folder (checkpoints hold config.json too)
        run = marker.parent
        progress = json.loads(marker.read_text())
        trial = is_trial(run)
        if not trial and progress.get("step", 0) < progress.get(
            "total_steps", 0
        ):  # rewritten at each checkpoint
            say(f"skipped {run}: still training ({progress['step']}/{progress['total_steps']} steps)")
            done.skipped += 1
            continue
        if not trial and not (final_eval_dir(run) / EVAL_FILE).is_file():  # being evaluated now
            say(f"skipped {run}: trained, final evaluation not written yet")
            done.skipped += 1
            continue
        for src in exported_files(RunFolder(run)):
            dst = to / src.relative_to(root)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)
            done.copied += 1
        # runs from before summary.json carried the wall time: keep the one the report found in
        # the checkpoint, which is not exported
        summary = RunFolder(to / run.relative_to(root)).summary_path
        data = json.loads(summary.read_text())
        if data.get("wall_seconds") is None and (wall := read_run(run).wall_seconds) is not None:
            data["wall_seconds"] = round(wall, 1)
            summary.write_text(json.dumps(data, indent=1) + "\n")
        if trial:
            if (best := run.parent / BEST_FILE).is_file():
                shutil.copyfile(best, to / best.relative_to(root))
        elif weight_seeds is None or int(RunFolder(run).read_config()["seed"]) in weight_seeds:
            done.weights += keep_weights(run, to / run.relative_to(root))
    return done
