"""The paper's tables, rebuilt from our runs: cells are mean ± std over seeds of success rates
(in %), each with the seeds and episodes behind it, beside the paper's number for reference.

    table1_markdown          DP vs MoE-DP per (task, condition), plus the average rows (paper Tab. I / II)
    ablation_markdown        MoE-DP auxiliary-loss variants LE / L / E / N, plus the average rows (Tab. V)
    ablation_skills_markdown the router's split of the demos per variant (the ablation's discussion)
    control_markdown         commanded subtask orders, successes / episodes (paper Tab. IV)
"""

from __future__ import annotations

import statistics
from collections import defaultdict
from dataclasses import dataclass

from moedp.report.runs import ControlResult, Run

NOMINAL = "nominal"
METRICS = ("max", "last")  # max: the paper's (best evaluation during training); last: the final one

# The paper's success rates (%), (DP, MoE-DP), per task and condition. Simulation tasks are its
# Table I, the three "real-world" tasks (simulated here) its Table II. Where the paper names a
# disturbance object only by kind ("Cube"), it is listed for each of our objects of that kind.
PAPER_TABLE1: dict[str, dict[str, tuple[float, float]]] = {
    "hammer_cleanup": {NOMINAL: (86.7, 84.0), "disturbed:hammer": (17.3, 33.3)},
    "kitchen": {NOMINAL: (93.3, 80.7), "disturbed:bread": (32.0, 48.7), "disturbed:pot": (18.7, 62.7)},
    "coffee_preparation": {NOMINAL: (52.7, 51.3), "disturbed:mug": (10.0, 16.0)},
    "mug_cleanup": {NOMINAL: (59.3, 62.0), "disturbed:mug": (32.7, 35.3)},
    "kitchen_cleanup": {NOMINAL: (52.7, 96.7), "disturbed:hammer": (12.0, 82.7)},
    "table_cleanup": {NOMINAL: (100.0, 100.0), **{f"disturbed:{c}_cube": (2.0, 98.0) for c in ("red", "green", "blue")}},
    "pick_two_cubes": {NOMINAL: (85.0, 90.0), "disturbed:green_cube": (5.0, 60.0), "disturbed:red_cube": (75.0, 90.0)},
    # the paper's row says "Cube" for the object put back; the issue and our task disturb the duck
    "duck_place_drawer_close": {NOMINAL: (90.0, 90.0), "disturbed:duck": (5.0, 70.0)},
    "duck_place_bowl_transport": {NOMINAL: (95.0, 100.0), "disturbed:duck": (20.0, 55.0),
                                  "disturbed:strawberry": (35.0, 80.0)},
}
PAPER_AVERAGE = {"sim": {NOMINAL: (74.1, 79.1), "disturbed": (17.8, 53.8)},
                 "real": {NOMINAL: (90.0, 93.3), "disturbed": (28.0, 71.0)}}
# The paper's Table II ("real-world") tasks; averaged apart from the simulation tasks, as there.
REAL_ROBOT_TASKS = ("pick_two_cubes", "duck_place_drawer_close", "duck_place_bowl_transport")
AVERAGE_LABEL = {"sim": "average, simulation tasks", "real": "average, real-robot tasks"}
# Table V: (LE, L, E, N) per task and condition
PAPER_ABLATION: dict[str, dict[str, tuple[float, float, float, float]]] = {
    "hammer_cleanup": {NOMINAL: (84.0, 82.0, 83.0, 82.7), "disturbed:hammer": (33.3, 19.7, 26.5, 22.7)},
    "kitchen_cleanup": {NOMINAL: (96.7, 86.0, 93.0, 86.0), "disturbed:hammer": (82.7, 65.3, 74.7, 54.7)},
    "table_cleanup": {NOMINAL: (100.0, 96.7, 98.3, 99.3),
                      **{f"disturbed:{c}_cube": (98.0, 33.3, 64.7, 44.0) for c in ("red", "green", "blue")}},
}
# Table IV: (human, VLM) successes out of 10, for a new subtask order
PAPER_CONTROL = {"pick_two_cubes": (7, 6), "duck_place_drawer_close": (9, 5), "duck_place_bowl_transport": (9, 5)}
ABLATION_VARIANTS = ("LE", "L", "E", "N")
TABLE1_VARIANTS = ("dp", "LE")  # DP against MoE-DP with the paper's two auxiliary losses


@dataclass
class Cell:
    """Success over seeds for one (group, condition, metric): rates in [0, 1]."""

    rates: list[float]
    episodes: list[int]

    @property
    def seeds(self) -> int:
        return len(self.rates)

    def text(self) -> str:
        if not self.rates:
            return "–"
        episodes = "/".join(str(e) for e in sorted(set(self.episodes)))
        spread = "" if self.std is None else f" ± {self.std:.1f}"
        return f"{self.mean:.1f}{spread} ({self.seeds}×{episodes})"

    @property
    def mean(self) -> float | None:
        return 100 * statistics.fmean(self.rates) if self.rates else None

    @property
    def std(self) -> float | None:
        """Population std over seeds, in %; None for fewer than two seeds (a "± 0.0" there would
        read as zero spread)."""
        return 100 * statistics.pstdev(self.rates) if len(self.rates) > 1 else None


def cell(runs: list[Run], condition: str, metric: str) -> Cell:
    rates, episodes = [], []
    for run in runs:
        rate = run.max_success(condition) if metric == "max" else run.last_success(condition)
        if rate is not None:
            rates.append(rate)
            episodes.append(run.episodes(condition) or 0)
    return Cell(rates, episodes)


def group_runs(runs: list[Run]) -> dict[tuple[str, str, str], list[Run]]:
    """(preset, task, variant) -> its runs, by seed."""
    groups: dict[tuple[str, str, str], list[Run]] = defaultdict(list)
    for run in runs:
        groups[(run.preset, run.task, run.variant)].append(run)
    for members in groups.values():
        members.sort(key=lambda r: r.seed)
    return groups


def conditions_of(runs: list[Run]) -> list[str]:
    """Every condition any of the runs was evaluated on, nominal first."""
    seen: dict[str, None] = {}
    for run in runs:
        seen.update(dict.fromkeys(run.conditions))
    return sorted(seen, key=lambda c: (c != NOMINAL, c))


def _fmt(value: float | None) -> str:
    return "–" if value is None else f"{value:.1f}"


def _mean(values: list[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return statistics.fmean(present) if present else None


def ablation_tasks(groups: dict[tuple[str, str, str], list[Run]]) -> list[tuple[str, str]]:
    """(preset, task) pairs with runs of two or more auxiliary-loss variants: LE alone is no ablation."""
    return sorted({(p, t) for p, t, _ in groups if sum((p, t, v) in groups for v in ABLATION_VARIANTS) > 1})


def _kind(condition: str) -> str:
    """What an average row pools: the nominal rows, or every disturbance's."""
    return NOMINAL if condition == NOMINAL else "disturbed"


def _rows_label(kind: str, rows: list) -> str:
    return f"{kind} ({len(rows)} row{'s' if len(rows) != 1 else ''})"


def table1_markdown(runs: list[Run], metric: str) -> list[str]:
    """DP vs MoE-DP (the paper's auxiliary-loss setting, variant LE), one table per preset."""
    groups = group_runs([r for r in runs if r.variant in TABLE1_VARIANTS])
    lines: list[str] = []
    for preset in sorted({p for p, _, _ in groups}):
        tasks = sorted({t for p, t, _ in groups if p == preset})
        lines += [f"**{preset}** — metric: {_metric_name(metric)}", "",
                  "| task | condition | DP | MoE-DP | paper DP | paper MoE-DP |",
                  "| --- | --- | --- | --- | --- | --- |"]
        # (group, kind) -> [(DP, MoE-DP)]; the average compares like with like: rows both methods have
        averages: dict[tuple[str, str], list[tuple[float | None, float | None]]] = defaultdict(list)
        for task in tasks:
            group = "real" if task in REAL_ROBOT_TASKS else "sim"
            dp, moe = groups.get((preset, task, "dp"), []), groups.get((preset, task, "LE"), [])
            for condition in conditions_of(dp + moe):
                a, b = cell(dp, condition, metric), cell(moe, condition, metric)
                paper = PAPER_TABLE1.get(task, {}).get(condition)
                if a.rates and b.rates:
                    averages[group, _kind(condition)].append((a.mean, b.mean))
                lines.append(f"| {task} | {condition} | {a.text()} | {b.text()} | "
                             f"{_fmt(paper[0]) if paper else '–'} | {_fmt(paper[1]) if paper else '–'} |")
        for group in ("sim", "real"):
            for kind in (NOMINAL, "disturbed"):
                rows = averages.get((group, kind), [])
                if not rows:
                    continue
                paper = PAPER_AVERAGE[group][kind]
                lines.append(f"| **{AVERAGE_LABEL[group]}** | {_rows_label(kind, rows)} | "
                             f"{_fmt(_mean([r[0] for r in rows]))} | {_fmt(_mean([r[1] for r in rows]))} | "
                             f"{_fmt(paper[0])} | {_fmt(paper[1])} |")
        lines.append("")
    return lines


def ablation_markdown(runs: list[Run], metric: str) -> list[str]:
    groups = group_runs([r for r in runs if r.variant in ABLATION_VARIANTS])
    tasks = ablation_tasks(groups)
    if not tasks:
        return []
    lines = [f"metric: {_metric_name(metric)}", "",
             "| preset | task | condition | " + " | ".join(ABLATION_VARIANTS) + " | paper LE / L / E / N |",
             "| --- | --- | --- | " + " | ".join("---" for _ in ABLATION_VARIANTS) + " | --- |"]
    # (preset, kind) -> [(our LE, L, E, N means, the paper's row)]; averaged over rows every variant has
    averages: dict[tuple[str, str], list[tuple[list[float], tuple | None]]] = defaultdict(list)
    for preset, task in tasks:
        members = [r for v in ABLATION_VARIANTS for r in groups.get((preset, task, v), [])]
        for condition in conditions_of(members):
            cells = [cell(groups.get((preset, task, v), []), condition, metric) for v in ABLATION_VARIANTS]
            paper = PAPER_ABLATION.get(task, {}).get(condition)
            if all(c.rates for c in cells):
                averages[preset, _kind(condition)].append(([c.mean for c in cells], paper))
            lines.append(f"| {preset} | {task} | {condition} | " + " | ".join(c.text() for c in cells) + " | "
                         + (" / ".join(_fmt(p) for p in paper) if paper else "–") + " |")
    for (preset, kind), rows in sorted(averages.items(), key=lambda kv: (kv[0][0], kv[0][1] != NOMINAL)):
        ours = [_fmt(_mean([r[0][i] for r in rows])) for i in range(len(ABLATION_VARIANTS))]
        papers = [r[1] for r in rows if r[1] is not None]
        paper = " / ".join(_fmt(_mean([p[i] for p in papers])) for i in range(len(ABLATION_VARIANTS))) if papers else "–"
        lines.append(f"| {preset} | **average** | {_rows_label(kind, rows)} | "
                     + " | ".join(ours) + f" | {paper} |")
    return lines + [""]


def ablation_skills_markdown(runs: list[Run]) -> list[str]:
    """The router's split of the demos per ablation variant: the paper's qualitative finding is
    that L alone stays near uniform (no specialisation) and E alone collapses onto few experts."""
    groups = group_runs([r for r in runs if r.variant in ABLATION_VARIANTS and r.skills is not None])
    tasks = ablation_tasks(groups)
    if not tasks:
        return []
    lines = ["| preset | task | variant | seeds | purity (chance) | NMI | routing entropy / ln N | experts used "
             "| busiest expert's share |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for preset, task in tasks:
        for variant in ABLATION_VARIANTS:
            members = groups.get((preset, task, variant), [])
            if not members:
                continue
            scores = [r.skills for r in members]

            def avg(name: str) -> float:
                return statistics.fmean(getattr(s, name) for s in scores)

            lines.append(f"| {preset} | {task} | {variant} | {len(scores)} | {avg('purity'):.2f} ({avg('purity_chance'):.2f}) "
                         f"| {avg('nmi'):.2f} | {avg('entropy'):.2f} | {avg('experts_used'):.1f} of {scores[0].num_experts} "
                         f"| {avg('busiest_share'):.2f} |")
    return lines + [""]


def control_markdown(controls: list[ControlResult]) -> list[str]:
    """The paper's numbers apply to new orders only; a demonstrated order is the control's baseline."""
    if not controls:
        return []
    lines = ["| task | controller | experts | commanded order | order seen in demos | successes | "
             "paper, new order (human / VLM) | run |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for c in sorted(controls, key=lambda c: (c.task, c.controller, c.demonstrated is False, c.order, c.expert_choice)):
        paper = PAPER_CONTROL.get(c.task) if c.demonstrated is not True else None
        seen = {True: "yes", False: "no", None: "?"}[c.demonstrated]
        lines.append(f"| {c.task} | {c.controller} | {c.expert_choice} | {' → '.join(c.order)} | {seen} | "
                     f"{c.successes}/{c.episodes} | {f'{paper[0]}/10 / {paper[1]}/10' if paper else '–'} | "
                     f"`{'/'.join(c.run.parts[-2:])}` |")
    return lines + [""]


def runs_markdown(runs: list[Run]) -> list[str]:
    lines = ["| preset | task | variant | seed | steps | train wall (min) | evaluations | folder |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in sorted(runs, key=lambda r: (r.preset, r.task, r.variant, r.seed)):
        wall = f"{r.wall_seconds / 60:.1f}" if r.wall_seconds else "–"
        evals = ", ".join(e.name for e in r.evaluations) or "none"
        lines.append(f"| {r.preset} | {r.task} | {r.variant} | {r.seed} | {r.steps} | {wall} | {evals} | `{r.path}` |")
    return lines + [""]


def _metric_name(metric: str) -> str:
    return {"max": "best evaluation during training (the paper's metric)",
            "last": "last evaluation"}[metric]
