"""Figures next to the report's tables: bar charts of Table I and of the ablation, learning curves (PNG)."""

from __future__ import annotations

import textwrap
from collections import Counter
from pathlib import Path

import numpy as np

from moedp.analysis.plots import pyplot
from moedp.policy.variants import MOE_DP, VARIANTS
from moedp.report.runs import Run
from moedp.report.tables import (
    ABLATION_VARIANTS,
    REF_MOE,
    ablation_tasks,
    cell,
    conditions_of,
    group_runs,
    table1_variants,
)

ABLATION_COLOURS = {"L": "#1b9e77", "E": "#7570b3", "N": "#e7298a"}  # LE is MoE-DP's own colour


def method_colours() -> dict[str, str]:
    """Report variant -> colour: DP and the other variants, MoE-DP (LE), then the ablation's."""
    return {
        **{name: v.colour for name, v in VARIANTS.items() if name != MOE_DP},
        REF_MOE: VARIANTS[MOE_DP].colour,
        **ABLATION_COLOURS,
    }


def method_labels() -> dict[str, str]:
    return {
        **{name: v.label for name, v in VARIANTS.items() if name != MOE_DP},
        REF_MOE: VARIANTS[MOE_DP].label,
    }


def _bar_values(
    groups: dict,
    recipe: str,
    task: str,
    variants: tuple[str, ...],
    metric: str,
    labels: list[str],
    values: dict[str, tuple[list, list]],
) -> None:
    """Append one bar group per condition of (recipe, task): mean and std over seeds per variant."""
    members = {v: groups.get((recipe, task, v), []) for v in variants}
    for condition in conditions_of([r for v in variants for r in members[v]]):
        # long task ids would run into their neighbours: wrap them on the underscores
        labels.append(
            f"{textwrap.fill(task.replace('_', ' '), 16)}\n{condition.replace('disturbed:', 'dist. ')}"
        )
        for variant in variants:
            c = cell(members[variant], condition, metric)
            values[variant][0].append(c.mean or 0.0)
            values[variant][1].append(np.nan if c.std is None else c.std)  # no error bar from one seed


def _grouped_bars(
    labels: list[str], values: dict[str, tuple[list, list]], names: dict[str, str], title: str, path: Path
) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(max(4.0, 0.65 * len(values) * len(labels)), 3.2))
    x, width = np.arange(len(labels)), 0.76 / len(values)
    for i, (variant, (means, stds)) in enumerate(values.items()):
        ax.bar(
            x + (i - (len(values) - 1) / 2) * width,
            means,
            width,
            yerr=stds,
            capsize=3,
            color=method_colours()[variant],
            label=names.get(variant, variant),
        )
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
    """One bar per method (DP, the dense baselines where run, MoE-DP) per (recipe, task, condition);
    error bars are the std over seeds."""
    table1 = table1_variants()
    groups = group_runs([r for r in runs if r.variant in table1])
    variants = tuple(v for v in table1 if any(g == v for _, _, g in groups))
    labels, values = [], {v: ([], []) for v in variants}
    for recipe, task in sorted({(p, t) for p, t, _ in groups}):
        _bar_values(groups, recipe, task, variants, metric, labels, values)
    if not labels:
        return None
    return _grouped_bars(labels, values, method_labels(), f"DP vs MoE-DP ({_metric_title(metric)})", path)


def ablation_bars(runs: list[Run], path: Path, metric: str = "max") -> Path | None:
    """LE / L / E / N bars per (recipe, task, condition) for the tasks with two or more variants."""
    groups = group_runs([r for r in runs if r.variant in ABLATION_VARIANTS])
    labels, values = [], {v: ([], []) for v in ABLATION_VARIANTS}
    for recipe, task in ablation_tasks(groups):
        _bar_values(groups, recipe, task, ABLATION_VARIANTS, metric, labels, values)
    if not labels:
        return None
    return _grouped_bars(labels, values, {}, f"auxiliary-loss ablation ({_metric_title(metric)})", path)


def learning_curves(runs: list[Run], path: Path) -> Path | None:
    """One panel per (recipe, task): diffusion loss against step, one colour per variant and a
    line per seed; then a success-against-epoch panel per task where runs were evaluated during
    training. (All tasks on one axis hid which curve was which once there were a dozen runs.)"""
    runs = [r for r in runs if r.losses]
    if not runs:
        return None

    def periodic(run):
        return [
            (e.order[1], e.success.get("nominal")) for e in run.evaluations if e.name.startswith("epoch_")
        ]

    by_task: dict[tuple[str, str], list[Run]] = {}
    colours, names = method_colours(), method_labels()
    order = {v: i for i, v in enumerate(colours)}  # DP, MoE-DP, then the ablation's variants
    for run in sorted(
        runs, key=lambda r: (r.recipe, r.task, order.get(r.variant, len(order)), r.variant, r.seed)
    ):
        by_task.setdefault((run.recipe, run.task), []).append(run)
    panels = [("loss", key, members) for key, members in by_task.items()]
    for key, members in by_task.items():
        if evaluated := [r for r in members if len(periodic(r)) > 1]:
            panels.append(("success", key, evaluated))
    one_recipe = len({recipe for recipe, _ in by_task}) == 1
    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    plt = pyplot()
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 2.6 * rows), squeeze=False)
    for ax in axes.flat[len(panels) :]:
        ax.set_visible(False)
    for ax, (kind, (recipe, task), members) in zip(axes.flat, panels):
        seeds = Counter(run.variant for run in members)
        for run in members:
            n = seeds.pop(run.variant, None)  # one legend entry per variant, on its first run
            label = None if n is None else f"{names.get(run.variant, run.variant)} ({n} seed{'s' * (n > 1)})"
            xy = zip(*run.losses) if kind == "loss" else zip(*periodic(run))
            ax.plot(
                *xy,
                lw=1,
                alpha=0.8,
                color=colours.get(run.variant),
                label=label,
                **({} if kind == "loss" else {"marker": "o", "ms": 3}),
            )
        if kind == "loss":
            ax.set_yscale("log")
        ax.set_xlabel("step" if kind == "loss" else "epoch", fontsize=8)
        ax.set_ylabel("diffusion loss" if kind == "loss" else "nominal success", fontsize=8)
        ax.set_title(task if one_recipe else f"{recipe}: {task}", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
