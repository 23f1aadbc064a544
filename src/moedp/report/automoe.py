"""Issue #29's comparison, per task: the paper's Table 2 MoE setting against the `--auto-moe`
search's choice and the in-run adaptive MoE, same recipe and budget, with what the search cost.

A folder given to `moedp report --automoe` (as `scripts/experiments.py automoe` writes it) holds
MoE-DP run folders of three kinds, told apart by what they are, not by where they lie:
- the search's trials, `<root>/auto_moe/<task>/<trial>/` (`moedp sweep --auto-moe`): not a row;
  their training and closed-loop scoring time is the search's cost, and `best.set` its choice;
- adaptive runs (config "adaptive" with every_steps > 0): the in-run alternative;
- any other MoE-DP run: a fixed setting (the search's choice, trained for every seed).
The Table 2 rows are the report's own MoE-DP runs (both auxiliary losses) of the same task.
"""

from __future__ import annotations

import json
import statistics
from dataclasses import dataclass, field
from pathlib import Path

from moedp.errors import ConfigError
from moedp.policy.variants import MOE_DP
from moedp.report.runs import ReportError, Run, find
from moedp.report.tables import cell, conditions_of
from moedp.sweep.auto_moe import BEST_FILE, KEYS, SCORE_EVAL, SEARCH_FOLDER, is_trial  # (imports no Ray)
from moedp.training.resolve import read_set_file


@dataclass
class Search:
    """One task's `--auto-moe` search as its trial folders left it."""

    trials: int = 0
    train_seconds: float = 0.0  # the trials' training wall time, summed (one core each)
    scoring_seconds: float = 0.0  # their closed-loop scoring, summed
    chosen: list[str] = field(default_factory=list)  # best.set's KEY=VALUE lines


@dataclass
class AutoMoe:
    fixed: list[Run] = field(default_factory=list)
    adaptive: list[Run] = field(default_factory=list)
    searches: dict[str, Search] = field(default_factory=dict)  # task -> its search


def read_automoe(folders: list[Path]) -> AutoMoe:
    runs, _ = find(folders)
    found = AutoMoe()
    for run in runs:
        if run.method != MOE_DP:
            raise ReportError(f"{run.path}: a {run.method} run; --automoe folders hold MoE-DP runs only")
        if is_trial(run.path):
            search = found.searches.setdefault(run.task, Search())
            search.trials += 1
            search.train_seconds += run.wall_seconds or 0.0
            scored = run.path / "eval" / SCORE_EVAL / "eval.json"
            if scored.is_file():
                search.scoring_seconds += (
                    json.loads(scored.read_text()).get("timing", {}).get("wall_seconds", 0.0)
                )
        else:
            (found.adaptive if run.is_adaptive else found.fixed).append(run)
    for folder in folders:
        for best in Path(folder).rglob(f"{SEARCH_FOLDER}/*/{BEST_FILE}"):
            try:
                chosen = read_set_file(best)
            except ConfigError as err:
                raise ReportError(str(err)) from None
            found.searches.setdefault(best.parent.name, Search()).chosen = chosen
    return found


MOE_SPELLING = {
    "num_experts": "{:g} experts",
    "top_k": "top-{:g}",
    "load_balance_weight": "λ {:.2g}",
    "entropy_weight": "β {:.2g}",
}


def moe_text(moe: dict) -> str:
    """A MoE setting as the table spells it, "16 experts, top-2, λ 0.1, β 0.01", of what it names
    (values as numbers or, from best.set, as written)."""
    return ", ".join(
        form.format(float(moe[key])) for key, form in MOE_SPELLING.items() if moe.get(key) is not None
    )


def chosen_moe(chosen: list[str]) -> dict:
    """best.set's KEY=VALUE lines as a `policy.moe` mapping of the searched settings."""
    values = dict(line.split("=", 1) for line in chosen)
    return {name: values[key] for name, key in KEYS.items() if key in values}


def setting(runs: list[Run]) -> str:
    """The runs' MoE setting as they started it (each different one once) and, for adaptive runs,
    where each seed's adaptation ended ("16 / 12 experts, β 0.0021 / 0.0013", seed by seed)."""
    starts = []
    for run in runs:
        text = moe_text(run.policy.get("moe") or {})
        if run.is_adaptive:
            text += (
                f"; adapting every {run.adaptive['every_steps']} steps (prune share "
                f"{run.adaptive.get('prune_share', 0):g}, target entropy "
                f"{run.adaptive.get('target_entropy')})"
            )
        starts.append(text)
    text = " / ".join(dict.fromkeys(starts))
    ends = [run.adapted for run in runs if run.is_adaptive and run.adapted]
    if ends:
        experts = " / ".join(str(end.get("active_experts")) for end in ends)
        betas = " / ".join(f"{end.get('entropy_weight', 0):.2g}" for end in ends)
        text += f" → {experts} experts, β {betas} at the end"
    return text


def automoe_markdown(reference: list[Run], found: AutoMoe, metric: str = "last") -> list[str]:
    """Rows per task: paper Table 2 (the reference MoE-DP runs), the search's choice, adaptive."""
    tasks = sorted({r.task for r in found.fixed + found.adaptive} | set(found.searches))
    if not tasks:
        return []
    lines = []
    for task in tasks:
        search = found.searches.get(task)
        # the Table 2 rows trained as the search's runs were (preset, precision, steps), where known
        recipes = {r.recipe for r in found.fixed + found.adaptive if r.task == task}
        groups = [
            (
                "paper Table 2",
                [
                    r
                    for r in reference
                    if r.task == task
                    and r.variant == "LE"
                    and not r.is_adaptive
                    and (not recipes or r.recipe in recipes)
                ],
                False,
            ),
            ("`--auto-moe` choice", [r for r in found.fixed if r.task == task], True),
            ("adaptive (in-run)", [r for r in found.adaptive if r.task == task], False),
        ]
        conditions = conditions_of([r for _, runs, _ in groups for r in runs])
        lines += [
            f"**{task}**",
            "",
            "| setting | MoE | " + " | ".join(conditions) + " | training per run (min) | search |",
            "| --- | --- | " + " | ".join("---" for _ in conditions) + " | --- | --- |",
        ]
        for label, runs, searched in groups:
            runs = sorted(runs, key=lambda r: r.seed)
            settings = setting(runs)
            if not settings and searched and search:
                settings = moe_text(chosen_moe(search.chosen)) + " (chosen, not trained yet)"
            cells = " | ".join(cell(runs, c, metric).text() for c in conditions)
            walls = [r.wall_seconds for r in runs if r.wall_seconds]
            wall = f"{statistics.fmean(walls) / 60:.0f}" if walls else "–"
            cost = _search_text(search) if searched else "–"
            lines.append(f"| {label} | {settings or '–'} | {cells} | {wall} | {cost} |")
        lines.append("")
    return lines


def _search_text(search: Search | None) -> str:
    if search is None:
        return "not run"
    return (
        f"{search.trials} trials: {search.train_seconds / 60:.0f} core-min training + "
        f"{search.scoring_seconds / 60:.0f} core-min closed-loop scoring"
    )
