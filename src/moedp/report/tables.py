"""The paper's tables, rebuilt from our runs: cells are mean ± std over seeds of success rates
(in %), each with the seeds and episodes behind it, beside the paper's number for reference.

    headline_markdown        every method's averages on the same rows, beside the paper's on those rows
    table1_markdown          DP (and the dense baselines) vs MoE-DP per (task, condition), plus the
                             average rows (paper Tab. I / II)
    parameters_markdown      total and active parameters of every method per task
    ablation_markdown        MoE-DP auxiliary-loss variants LE / L / E / N, plus the average rows (Tab. V)
    ablation_skills_markdown the router's split of the demos per variant (the ablation's discussion)
    control_markdown         commanded subtask orders, successes / episodes (paper Tab. IV)
"""

from __future__ import annotations

import statistics
from collections import defaultdict
from dataclasses import dataclass

from moedp.evaluation.conditions import NOMINAL
from moedp.policy.variants import DP, MOE_DP, VARIANTS
from moedp.report.runs import ControlResult, Run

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
    "table_cleanup": {
        NOMINAL: (100.0, 100.0),
        **{f"disturbed:{c}_cube": (2.0, 98.0) for c in ("red", "green", "blue")},
    },
    "pick_two_cubes": {
        NOMINAL: (85.0, 90.0),
        "disturbed:green_cube": (5.0, 60.0),
        "disturbed:red_cube": (75.0, 90.0),
    },
    # the paper's row says "Cube" for the object put back; the issue and our task disturb the duck
    "duck_place_drawer_close": {NOMINAL: (90.0, 90.0), "disturbed:duck": (5.0, 70.0)},
    "duck_place_bowl_transport": {
        NOMINAL: (95.0, 100.0),
        "disturbed:duck": (20.0, 55.0),
        "disturbed:strawberry": (35.0, 80.0),
    },
}
# The paper's own average rows, over all of its rows (7 nominal + disturbed rows in Table I, 5 in
# Table II): quoted beside the tables; the tables compare with the paper's mean over *our* rows.
PAPER_AVERAGE = {
    "sim": {NOMINAL: (74.1, 79.1), "disturbed": (17.8, 53.8)},
    "real": {NOMINAL: (90.0, 93.3), "disturbed": (28.0, 71.0)},
}
# The paper's Table II ("real-world") tasks; averaged apart from the simulation tasks, as there.
REAL_ROBOT_TASKS = ("pick_two_cubes", "duck_place_drawer_close", "duck_place_bowl_transport")
AVERAGE_LABEL = {"sim": "average, simulation tasks", "real": "average, real-robot tasks"}
# Table V: (LE, L, E, N) per task and condition
PAPER_ABLATION: dict[str, dict[str, tuple[float, float, float, float]]] = {
    "hammer_cleanup": {NOMINAL: (84.0, 82.0, 83.0, 82.7), "disturbed:hammer": (33.3, 19.7, 26.5, 22.7)},
    "kitchen_cleanup": {NOMINAL: (96.7, 86.0, 93.0, 86.0), "disturbed:hammer": (82.7, 65.3, 74.7, 54.7)},
    "table_cleanup": {
        NOMINAL: (100.0, 96.7, 98.3, 99.3),
        **{f"disturbed:{c}_cube": (98.0, 33.3, 64.7, 44.0) for c in ("red", "green", "blue")},
    },
}
# Table IV: (human, VLM) successes out of 10, for a new subtask order
PAPER_CONTROL = {
    "pick_two_cubes": (7, 6),
    "duck_place_drawer_close": (9, 5),
    "duck_place_bowl_transport": (9, 5),
}
# A run's report variant is its method (moedp.policy.variants), except that MoE-DP runs are told
# apart by their auxiliary losses: LE both (MoE-DP itself), L, E, N (the ablation's, paper Table V)
ABLATION_VARIANTS = ("LE", "L", "E", "N")
REF_DP, REF_MOE = DP, "LE"  # the paper's two columns, which the average rows and the paper's numbers pair


def table1_variants() -> tuple[str, ...]:
    """Table I's columns: DP and the other variants (the dense baselines: DP + one MLP of MoE-DP's
    active compute / total parameters), then MoE-DP with the paper's two auxiliary losses; a
    column appears where such runs exist."""
    return (*(name for name in VARIANTS if name != MOE_DP), REF_MOE)


def dense_variants() -> tuple[str, ...]:
    """The variants with a dense layer in the MoE's place: the ablation's "no routing at all" end."""
    return tuple(name for name, v in VARIANTS.items() if v.bottleneck == "dense")


def variant_labels() -> dict[str, str]:
    moe = VARIANTS[MOE_DP].label
    return {
        **{name: v.label for name, v in VARIANTS.items() if name != MOE_DP},
        REF_MOE: moe,
        **{v: f"{moe} {v}" for v in ABLATION_VARIANTS[1:]},
    }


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
        # the episodes of the evaluation behind the rate: a best one may have had fewer
        if (evaluation := run.evaluation(condition, metric)) is not None:
            rates.append(evaluation.success[condition])
            episodes.append(evaluation.episodes.get(condition, 0))
    return Cell(rates, episodes)


def group_runs(runs: list[Run]) -> dict[tuple[str, str, str], list[Run]]:
    """(recipe, task, variant) -> its runs, by seed (Run.recipe: preset, precision, length)."""
    groups: dict[tuple[str, str, str], list[Run]] = defaultdict(list)
    for run in runs:
        groups[(run.recipe, run.task, run.variant)].append(run)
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
    """(recipe, task) pairs with runs of two or more auxiliary-loss variants: LE alone is no ablation."""
    return sorted({(p, t) for p, t, _ in groups if sum((p, t, v) in groups for v in ABLATION_VARIANTS) > 1})


def _kind(condition: str) -> str:
    """What an average row pools: the nominal rows, or every disturbance's."""
    return NOMINAL if condition == NOMINAL else "disturbed"


def _rows_label(kind: str, rows: list) -> str:
    return f"{kind} ({len(rows)} row{'s' if len(rows) != 1 else ''})"


def _present(groups: dict, recipe: str, variants: tuple[str, ...]) -> list[str]:
    return [v for v in variants if any(p == recipe and g == v for p, _, g in groups)]


def _paper_row(task: str, condition: str) -> tuple[float, float] | None:
    return PAPER_TABLE1.get(task, {}).get(condition)


def _same_rows_mean(rows: list[dict[str, float | None]], key: str) -> float | None:
    """The mean of one column over the rows, or None unless every row has it (like with like)."""
    values = [r.get(key) for r in rows]
    return statistics.fmean(values) if values and all(v is not None for v in values) else None


def _average_row(cells: dict[str, Cell], task: str, condition: str) -> dict[str, float | None] | None:
    """One row of an average: every method's mean and the paper's DP / MoE-DP, or None unless
    both DP and MoE-DP have the row (the rows an average pools)."""
    if not (cells.get(REF_DP) and cells[REF_DP].rates and cells.get(REF_MOE) and cells[REF_MOE].rates):
        return None
    paper = _paper_row(task, condition)
    return {
        **{v: c.mean for v, c in cells.items()},
        "paper dp": paper[0] if paper else None,
        "paper LE": paper[1] if paper else None,
    }


def _average_cells(rows: list[dict[str, float | None]], variants: list[str]) -> str:
    """The cells of an average line: each method's, then the paper's DP and MoE-DP, over the same rows."""
    return " | ".join(_fmt(_same_rows_mean(rows, key)) for key in (*variants, "paper dp", "paper LE"))


def table1_markdown(runs: list[Run], metric: str) -> list[str]:
    """DP (and the dense baselines, where run) vs MoE-DP with the paper's auxiliary losses, one
    table per recipe. Average rows pool the rows that DP and MoE-DP both have; a dense column's
    average is given only where it has all of them, and the paper's over the same rows."""
    table1, labels = table1_variants(), variant_labels()
    groups = group_runs([r for r in runs if r.variant in table1])
    lines: list[str] = []
    for recipe in sorted({p for p, _, _ in groups}):
        variants = _present(groups, recipe, table1)
        tasks = sorted({t for p, t, _ in groups if p == recipe})
        lines += [
            f"**{recipe}** — metric: {_metric_name(metric)}",
            "",
            "| task | condition | "
            + " | ".join(labels[v] for v in variants)
            + " | paper DP | paper MoE-DP |",
            "| --- | --- | " + " | ".join("---" for _ in variants) + " | --- | --- |",
        ]
        averages: dict[tuple[str, str], list[dict[str, float | None]]] = defaultdict(list)
        for task in tasks:
            group = "real" if task in REAL_ROBOT_TASKS else "sim"
            members = {v: groups.get((recipe, task, v), []) for v in variants}
            for condition in conditions_of([r for m in members.values() for r in m]):
                cells = {v: cell(members[v], condition, metric) for v in variants}
                paper = _paper_row(task, condition)
                if (row := _average_row(cells, task, condition)) is not None:
                    averages[group, _kind(condition)].append(row)
                lines.append(
                    f"| {task} | {condition} | " + " | ".join(cells[v].text() for v in variants) + " | "
                    f"{_fmt(paper[0]) if paper else '–'} | {_fmt(paper[1]) if paper else '–'} |"
                )
        for group in ("sim", "real"):
            for kind in (NOMINAL, "disturbed"):
                rows = averages.get((group, kind), [])
                if not rows:
                    continue
                lines.append(
                    f"| **{AVERAGE_LABEL[group]}** | {_rows_label(kind, rows)} "
                    f"| {_average_cells(rows, variants)} |"
                )
        if averages:
            quoted = "; ".join(
                f"{AVERAGE_LABEL[g].split(', ')[1]} {k} {PAPER_AVERAGE[g][k][0]} / {PAPER_AVERAGE[g][k][1]}"
                for g in ("sim", "real")
                for k in (NOMINAL, "disturbed")
            )
            lines += [
                "",
                "Average rows: ours over the rows both DP and MoE-DP have, the paper's over the same "
                f"rows. The paper's own averages over all its rows (DP / MoE-DP): {quoted}.",
            ]
        lines.append("")
    return lines


def _task_set_scope(name: str, tasks: set[str]):
    """A lead-table scope over a set of tasks, named with them: (label, whether a task is in it)."""
    return f"{name} ({', '.join(sorted(tasks))})", lambda t: t in tasks


def headline_markdown(runs: list[Run], metric: str = "last") -> list[str]:
    """One short table: every method's mean success on one set of rows per scope (Table I's
    simulation tasks, Table II's real-robot tasks, the ablation's tasks, the tasks DP-MLP-wide
    ran on), the rows that DP and MoE-DP both have; a method without all of a scope's rows gets
    '–'. The paper's means over the same rows beside them."""
    variants = [v for v in (*table1_variants(), *ABLATION_VARIANTS[1:]) if any(r.variant == v for r in runs)]
    if REF_DP not in variants or REF_MOE not in variants:
        return []
    labels = variant_labels()
    groups = group_runs(runs)

    def scopes(recipe: str) -> list:
        # the ablation's rows are where its loss variants ran with this recipe (a dense baseline
        # elsewhere adds none); likewise the parameter-matched dense baseline's: a few tasks only
        ablation = {t for p, t in ablation_tasks(groups) if p == recipe}
        return [
            ("simulation tasks (Table I)", lambda t: t not in REAL_ROBOT_TASKS),
            ("real-robot tasks (Table II)", lambda t: t in REAL_ROBOT_TASKS),
            _task_set_scope("ablation tasks", ablation),
            *(
                _task_set_scope(f"{v.label} tasks", {t for p, t, g in groups if p == recipe and g == name})
                for name, v in VARIANTS.items()
                if v.own_headline_scope
            ),
        ]

    lines = [
        f"metric: {_metric_name(metric)}; mean over rows (task × condition) of the mean over seeds",
        "",
        "| rows | " + " | ".join(labels[v] for v in variants) + " | paper DP | paper MoE-DP |",
        "| --- | " + " | ".join("---" for _ in variants) + " | --- | --- |",
    ]
    recipes = sorted({p for p, _, _ in groups})
    for recipe in recipes:
        for name, in_scope in scopes(recipe):
            for kind in (NOMINAL, "disturbed"):
                rows: list[dict[str, float | None]] = []
                for task in sorted({t for p, t, _ in groups if p == recipe and in_scope(t)}):
                    members = {v: groups.get((recipe, task, v), []) for v in variants}
                    for condition in conditions_of(members[REF_DP] + members[REF_MOE]):
                        if _kind(condition) != kind:
                            continue
                        cells = {v: cell(members[v], condition, metric) for v in variants}
                        if (row := _average_row(cells, task, condition)) is not None:
                            rows.append(row)
                if rows:
                    label = f"{name}, {_rows_label(kind, rows)}"
                    label = f"{recipe}: {label}" if len(recipes) > 1 else label
                    lines.append(f"| {label} | {_average_cells(rows, variants)} |")
    return lines + [""]


def parameters_markdown(runs: list[Run]) -> list[str]:
    """Total and active parameters (what one observation step runs through) per method and task,
    built from each run's config (the sizes depend on the task's state and its MoE setting)."""
    from moedp.policy import DiffusionPolicy, PolicyConfig

    table1, labels = table1_variants(), variant_labels()
    seen: dict[tuple[str, str, str], tuple[int, int]] = {}
    for run in runs:
        key = (run.recipe, run.task, run.variant)
        if key in seen or run.variant not in table1 or not run.policy:
            continue
        policy = DiffusionPolicy(PolicyConfig.from_dict(run.policy))
        seen[key] = (policy.num_parameters(), policy.num_active_parameters())
    if not seen:
        return []
    variants = [v for v in table1 if any(k[2] == v for k in seen)]
    lines = [
        "| recipe | task | " + " | ".join(labels[v] for v in variants) + " |",
        "| --- | --- | " + " | ".join("---" for _ in variants) + " |",
    ]
    for recipe, task in sorted({(p, t) for p, t, _ in seen}):
        texts = []
        for v in variants:
            counts = seen.get((recipe, task, v))
            texts.append("–" if counts is None else f"{counts[0] / 1e3:.1f}k / {counts[1] / 1e3:.1f}k")
        lines.append(f"| {recipe} | {task} | " + " | ".join(texts) + " |")
    return lines + [""]


def recovery_markdown(runs: list[Run]) -> list[str]:
    """Per disturbed row and method: in how many episodes of the last evaluations (summed over
    seeds) the policy completed the subtask the disturbance interrupted, of those where it fired."""
    groups = group_runs(runs)
    order = (
        *table1_variants()[:-1],
        "N",
        "L",
        "E",
        REF_MOE,
    )  # DP and the baselines, then fewest losses first
    variants = [v for v in order if any(g == v for _, _, g in groups)]
    rows = []
    for recipe, task in sorted({(p, t) for p, t, _ in groups}):
        members = [r for (p, t, _), rs in groups.items() if (p, t) == (recipe, task) for r in rs]
        for condition in [c for c in conditions_of(members) if c != NOMINAL]:
            texts = []
            for v in variants:
                counts = [c for r in groups.get((recipe, task, v), []) if (c := r.recovered(condition))]
                done, fired = sum(c[0] for c in counts), sum(c[1] for c in counts)
                texts.append(f"{done}/{fired} ({100 * done / fired:.0f}%)" if fired else "–")
            if any(t != "–" for t in texts):
                rows.append(f"| {recipe} | {task} | {condition} | " + " | ".join(texts) + " |")
    if not rows:
        return []
    labels = variant_labels()
    return [
        "| recipe | task | condition | " + " | ".join(labels[v] for v in variants) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in variants) + " |",
        *rows,
        "",
    ]


def ablation_markdown(runs: list[Run], metric: str) -> list[str]:
    """LE / L / E / N per (task, condition), and the dense baseline where it was run: the
    ablation's "no routing at all" end. Averages over the rows all four variants have; a dense
    column's only where it has every one of them."""
    groups = group_runs([r for r in runs if r.variant in ABLATION_VARIANTS + dense_variants()])
    tasks = ablation_tasks(groups)
    if not tasks:
        return []
    dense = [v for v in dense_variants() if any(g == v and (p, t) in tasks for p, t, g in groups)]
    labels = variant_labels()
    columns = [*ABLATION_VARIANTS, *dense]
    lines = [
        f"metric: {_metric_name(metric)}",
        "",
        "| recipe | task | condition | "
        + " | ".join(labels[v] if v in dense else v for v in columns)
        + " | paper LE / L / E / N |",
        "| --- | --- | --- | " + " | ".join("---" for _ in columns) + " | --- |",
    ]
    # (recipe, kind) -> [({variant: our mean}, the paper's row)]
    averages: dict[tuple[str, str], list[tuple[dict[str, float | None], tuple | None]]] = defaultdict(list)
    for recipe, task in tasks:
        members = [r for v in ABLATION_VARIANTS for r in groups.get((recipe, task, v), [])]
        for condition in conditions_of(members):
            cells = {v: cell(groups.get((recipe, task, v), []), condition, metric) for v in columns}
            paper = PAPER_ABLATION.get(task, {}).get(condition)
            if all(cells[v].rates for v in ABLATION_VARIANTS):
                averages[recipe, _kind(condition)].append(({v: c.mean for v, c in cells.items()}, paper))
            lines.append(
                f"| {recipe} | {task} | {condition} | "
                + " | ".join(cells[v].text() for v in columns)
                + " | "
                + (" / ".join(_fmt(p) for p in paper) if paper else "–")
                + " |"
            )
    for (recipe, kind), rows in sorted(averages.items(), key=lambda kv: (kv[0][0], kv[0][1] != NOMINAL)):
        ours = [_fmt(_same_rows_mean([r[0] for r in rows], v)) for v in columns]
        papers = [r[1] for r in rows if r[1] is not None]
        paper = (
            " / ".join(_fmt(_mean([p[i] for p in papers])) for i in range(len(ABLATION_VARIANTS)))
            if papers
            else "–"
        )
        lines.append(
            f"| {recipe} | **average** | {_rows_label(kind, rows)} | " + " | ".join(ours) + f" | {paper} |"
        )
    return lines + [""]


def ablation_skills_markdown(runs: list[Run]) -> list[str]:
    """The router's split of the demos per ablation variant: the paper's qualitative finding is
    that L alone stays near uniform (no specialisation) and E alone collapses onto few experts."""
    groups = group_runs([r for r in runs if r.variant in ABLATION_VARIANTS and r.skills is not None])
    tasks = ablation_tasks(groups)
    if not tasks:
        return []
    lines = [
        "| recipe | task | variant | seeds | purity (chance) | NMI | routing entropy / ln N | experts used "
        "| busiest expert's share |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for recipe, task in tasks:
        for variant in ABLATION_VARIANTS:
            members = groups.get((recipe, task, variant), [])
            if not members:
                continue
            scores = [r.skills for r in members]

            def avg(name: str) -> float:
                return statistics.fmean(getattr(s, name) for s in scores)

            lines.append(
                f"| {recipe} | {task} | {variant} | {len(scores)} | {avg('purity'):.2f} "
                f"({avg('purity_chance'):.2f}) | {avg('nmi'):.2f} | {avg('entropy'):.2f} | "
                f"{avg('experts_used'):.1f} of {scores[0].num_experts} | {avg('busiest_share'):.2f} |"
            )
    return lines + [""]


def control_markdown(controls: list[ControlResult]) -> list[str]:
    """The paper's numbers apply to new orders only; a demonstrated order is the control's baseline.
    Beside each, the steered policy's own nominal success: a remedy must not buy the order with it."""
    if not controls:
        return []
    lines = [
        "| task | controller | experts | context | commanded order | order seen in demos | successes | "
        "subtasks done in order (mean) | policy nominal | paper, new order (human / VLM) | run |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c in sorted(
        controls,
        key=lambda c: (
            c.task,
            c.run.parts[-3:],
            c.controller,
            c.demonstrated is False,
            c.order,
            c.context,
            c.expert_choice,
        ),
    ):
        paper = PAPER_CONTROL.get(c.task) if c.demonstrated is not True else None
        seen = {True: "yes", False: "no", None: "?"}[c.demonstrated]
        prefix = f"{c.prefix_done:.1f} of {len(c.order)}" if c.prefix_done is not None else "–"
        nominal = f"{100 * c.nominal:.0f} %" if c.nominal is not None else "–"
        lines.append(
            f"| {c.task} | {c.controller} | {c.expert_choice} | {c.context} | {' → '.join(c.order)} | {seen} "
            f"| {c.successes}/{c.episodes} | {prefix} | {nominal} | "
            f"{f'{paper[0]}/10 / {paper[1]}/10' if paper else '–'} | `{'/'.join(c.run.parts[-3:])}` |"
        )
    return lines + [""]


def runs_markdown(runs: list[Run]) -> list[str]:
    lines = [
        "| recipe | task | variant | seed | steps | train wall (min) | evaluations | folder |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in sorted(runs, key=lambda r: (r.recipe, r.task, r.variant, r.seed)):
        wall = f"{r.wall_seconds / 60:.1f}" if r.wall_seconds else "–"
        evals = ", ".join(e.name for e in r.evaluations) or "none"
        lines.append(
            f"| {r.recipe} | {r.task} | {r.variant} | {r.seed} | {r.steps} | {wall} | {evals} | `{r.path}` |"
        )
    return lines + [""]


def metrics_measured(runs: list[Run]) -> tuple[str, ...]:
    """The metrics these runs can tell apart. "max" (best of a run's evaluations, the paper's
    best-during-training metric) is its own table only where some run was evaluated more than once
    on a condition; with one evaluation per run it is the last one under another name."""
    repeated = any(
        sum(condition in e.success for e in r.evaluations) > 1 for r in runs for condition in r.conditions
    )
    return METRICS if repeated else ("last",)


def _metric_name(metric: str) -> str:
    return {
        "max": "best of each run's evaluations (the paper's metric: best evaluation during training)",
        "last": "last evaluation of each run",
    }[metric]
