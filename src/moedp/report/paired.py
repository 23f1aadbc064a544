"""Two sets of runs side by side, seed for seed: e.g. the same recipe in float32 and in bf16.

Runs pair by (task, variant, seed): the method, and for MoE-DP its auxiliary-loss variant, so
an ablation's L / E / N runs never stand in for the paper's LE. Per pair: the final diffusion
loss (mean of the last LOSS_LOGS logged values, since one log is one batch) and the last
evaluation's success on each condition both evaluated, with the disturbed conditions' recovered
counts; then per (task, variant) the mean over the seeds both sides have. Runs without a
partner, or not evaluated yet on either side, are listed, not dropped silently.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from moedp.evaluation.conditions import NOMINAL
from moedp.report.runs import Run
from moedp.report.tables import REF_MOE

LOSS_LOGS = 10


def final_loss(run: Run) -> float | None:
    losses = [loss for _, loss in run.losses[-LOSS_LOGS:]]
    return float(np.mean(losses)) if losses else None


def name(run: Run) -> str:
    """The method, with an MoE-DP run's auxiliary-loss variant where it is not the paper's."""
    return run.method if run.variant in (run.method, REF_MOE) else f"{run.method} {run.variant}"


def pair_runs(a: list[Run], b: list[Run]) -> tuple[list[tuple[Run, Run]], list[Run]]:
    """(pairs by (task, variant, seed), in that order, both sides evaluated; the other runs)."""
    key = lambda run: (run.task, run.variant, run.seed)  # noqa: E731
    by_key = {key(run): run for run in b}
    pairs = [
        (run, by_key[key(run)])
        for run in sorted(a, key=key)
        if key(run) in by_key and run.evaluations and by_key[key(run)].evaluations
    ]
    paired = {key(x) for x, _ in pairs}
    return pairs, [run for run in [*a, *b] if key(run) not in paired]


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.0f}"


def _recovered(run: Run, condition: str) -> str:
    counts = run.recovered(condition)
    fired = counts is not None and counts[1] > 0 and condition != NOMINAL
    return f" ({counts[0]}/{counts[1]})" if fired else ""


def paired_markdown(a: list[Run], b: list[Run], labels: tuple[str, str]) -> list[str]:
    """A markdown table per (task, method): one row per seed, then the mean row."""
    pairs, alone = pair_runs(a, b)
    groups: dict[tuple[str, str], list[tuple[Run, Run]]] = defaultdict(list)
    for x, y in pairs:
        groups[(x.task, name(x))].append((x, y))
    lines: list[str] = []
    for (task, method), group in groups.items():
        conditions = [
            c
            for c in group[0][0].conditions
            if all(c in x.conditions and c in y.conditions for x, y in group)
        ]
        head = ["seed", "steps", f"loss {labels[0]}", f"loss {labels[1]}"]
        for condition in conditions:
            head += [f"{condition} {labels[0]}", f"{condition} {labels[1]}"]
        lines += [
            f"**{task}, {method}** (success %, recovered / fired in brackets)",
            "",
            "| " + " | ".join(head) + " |",
            "|" + " --- |" * len(head),
        ]
        for x, y in group:
            row = [
                str(x.seed),
                f"{x.steps} / {y.steps}",
                f"{final_loss(x) or float('nan'):.4f}",
                f"{final_loss(y) or float('nan'):.4f}",
            ]
            for condition in conditions:
                row += [
                    _pct(x.last_success(condition)) + _recovered(x, condition),
                    _pct(y.last_success(condition)) + _recovered(y, condition),
                ]
            lines.append("| " + " | ".join(row) + " |")
        mean = [
            "mean",
            "",
            f"{np.mean([final_loss(x) for x, _ in group]):.4f}",
            f"{np.mean([final_loss(y) for _, y in group]):.4f}",
        ]
        for condition in conditions:
            mean += [
                _pct(np.mean([x.last_success(condition) for x, _ in group])),
                _pct(np.mean([y.last_success(condition) for _, y in group])),
            ]
        lines += ["| " + " | ".join(f"**{v}**" if v else v for v in mean) + " |", ""]
    if alone:
        lines.append(
            "Not paired (no partner, or not evaluated yet): "
            + ", ".join(
                f"{run.path} ({run.task}, {name(run)}, seed "
                f"{run.seed}{'' if run.evaluations else ', no evaluation'})"
                for run in alone
            )
        )
    return lines
