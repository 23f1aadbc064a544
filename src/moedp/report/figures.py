"""Figures next to the report's tables: bar charts of Table I and of the ablation, learning curves (PNG)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from moedp.analysis.plots import pyplot
from moedp.report.runs import Run
from moedp.report.tables import ABLATION_VARIANTS, TABLE1_VARIANTS, ablation_tasks, cell, conditions_of, group_runs

METHOD_COLOURS = {"dp": "#8c8c8c", "LE": "#d95f02", "L": "#1b9e77", "E": "#7570b3", "N": "#e7298a"}
METHOD_LABELS = {"dp": "DP", "LE": "MoE-DP"}


def _bar_values(groups: dict, preset: str, task: str, variants: tuple[str, ...], metric: str,
                labels: list[str], values: dict[str, tuple[list, list]]) -> None:
    """Append one bar group per condition of (preset, task): mean and std over seeds per variant."""
    members = {v: groups.get((preset, task, v), []) for v in variants}
    for condition in conditions_of([r for v in variants for r in members[v]]):
        # long task ids would run into their neighbours: wrap them on the underscores
        labels.append(f"{textwrap.fill(task.replace('_', ' '), 16)}\n{condition.replace('disturbed:', 'dist. ')}")
        for variant in variants:
            c = cell(members[variant], condition, metric)
            values[variant][0].append(c.mean or 0.0)
            values[variant][1].append(c.std)


def _grouped_bars(labels: list[str], values: dict[str, tuple[list, list]], names: dict[str, str], title: str,
                  path: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(max(4.0, 0.65 * len(values) * len(labels)), 3.2))
    x, width = np.arange(len(labels)), 0.76 / len(values)
    for i, (variant, (means, stds)) in enumerate(values.items()):
        ax.bar(x + (i - (len(values) - 1) / 2) * width, means, width, yerr=stds, capsize=3,
               color=METHOD_COLOURS[variant], label=names.get(variant, variant))
    ax.set_xticks(x, labels, fontsize=7)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 122)  # room above 100 % for a one-row legend that covers no bar
    ax.set_yticks(range(0, 101, 20))
    ax.legend(fontsize=8, loc="upper center", ncol=len(values), frameon=False)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _metric_title(metric: str) -> str:
    return "best evaluation" if metric == "max" else "last evaluation"


def table1_bars(runs: list[Run], path: Path, metric: str = "max") -> Path | None:
    """One bar pair (DP, MoE-DP) per (preset, task, condition); error bars are the std over seeds."""
    groups = group_runs([r for r in runs if r.variant in TABLE1_VARIANTS])
    labels, values = [], {v: ([], []) for v in TABLE1_VARIANTS}
    for preset, task in sorted({(p, t) for p, t, _ in groups}):
        _bar_values(groups, preset, task, TABLE1_VARIANTS, metric, labels, values)
    if not labels:
        return None
    return _grouped_bars(labels, values, METHOD_LABELS, f"DP vs MoE-DP ({_metric_title(metric)})", path)


def ablation_bars(runs: list[Run], path: Path, metric: str = "max") -> Path | None:
    """LE / L / E / N bars per (preset, task, condition) for the tasks with two or more variants."""
    groups = group_runs([r for r in runs if r.variant in ABLATION_VARIANTS])
    labels, values = [], {v: ([], []) for v in ABLATION_VARIANTS}
    for preset, task in ablation_tasks(groups):
        _bar_values(groups, preset, task, ABLATION_VARIANTS, metric, labels, values)
    if not labels:
        return None
    return _grouped_bars(labels, values, {}, f"auxiliary-loss ablation ({_metric_title(metric)})", path)


def learning_curves(runs: list[Run], path: Path) -> Path | None:
    """Diffusion loss against step for every run (and success against step where a run was
    evaluated more than once), one colour per method."""
    runs = [r for r in runs if r.losses]
    if not runs:
        return None
    evaluated = [r for r in runs if len([e for e in r.evaluations if e.name.startswith("epoch_")]) > 1]
    plt = pyplot()
    fig, axes = plt.subplots(1, 2 if evaluated else 1, figsize=(9 if evaluated else 5, 3.2), squeeze=False)
    ax = axes[0, 0]
    for run in sorted(runs, key=lambda r: (r.task, r.variant, r.seed)):
        steps, losses = zip(*run.losses)
        ax.plot(steps, losses, lw=1, color=METHOD_COLOURS.get(run.variant), alpha=0.8,
                label=f"{run.task} {METHOD_LABELS.get(run.variant, run.variant)} s{run.seed}")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("diffusion loss")
    ax.legend(fontsize=6)
    if evaluated:
        ax = axes[0, 1]
        for run in evaluated:
            points = [(e.order[1], e.success.get("nominal")) for e in run.evaluations if e.name.startswith("epoch_")]
            ax.plot(*zip(*points), marker="o", ms=3, color=METHOD_COLOURS.get(run.variant),
                    label=f"{run.task} {METHOD_LABELS.get(run.variant, run.variant)} s{run.seed}")
        ax.set_xlabel("epoch")
        ax.set_ylabel("nominal success")
        ax.legend(fontsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
