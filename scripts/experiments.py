"""Resumable CPU-scale experiments, one command per table of the paper, then `export` + report.
`table1` and `ablation` are grids run by `moedp sweep` (Ray Tune; `RAY_ADDRESS` for a cluster).

    python scripts/experiments.py table1 --tasks table_cleanup pick_two_cubes --seeds 0 1 2
        [--methods moe_dp dp dp_mlp dp_mlp_wide] [--root runs/cpu_lowdim] [--data data] [--demos 100]
        [--episodes 50] [--preset cpu_lowdim|cpu_image]
        [--conditions both] [--eval-every N] [--set key=value ...]
    python scripts/experiments.py ablation --tasks hammer_cleanup table_cleanup --seeds 0 1 2
        [--variants LE L E N] [same options]
    python scripts/experiments.py control --tasks pick_two_cubes --order red_cube,green_cube
        [--seeds 0] [--episodes 10] [--controller oracle] [--expert-choice shares|masked|masked_top1]
        [--context real|demo]
    python scripts/experiments.py automoe --tasks table_cleanup kitchen_cleanup --seeds 0 1 2
        [--variants chosen adaptive] [--root runs/automoe] [--reference runs/cpu_lowdim] [--samples 16]
        [--rung-steps 2000] [--rungs 4]
        [--score-top 3] [--score-episodes 20] [same options as table1]
    python scripts/experiments.py export --root runs/cpu_lowdim --to results/cpu_lowdim   # = moedp export
    moedp report results/cpu_lowdim results/bf16_lowdim_56k results/image \\
        --controls results/control_remedies --automoe results/automoe --out docs/results.md \\
        --notes results/NOTES.md --overwrite

Every stage is skipped when its output exists and resumed when it was interrupted, so a
command can be run again and again on a machine that may stop at any moment. Per (task,
method, seed) the run folder is ROOT/<task>/<method>/seed<k>/ (ablation variants:
ROOT/<task>/moe_dp_<variant>/seed<k>/, LE being the plain moe_dp run; moedp.sweep.grid) and its
final evaluation RUN/eval/final/eval.json. `control` steers the table1 MoE-DP run (RUN/control/...).
`export` is `moedp export` (moedp.report.export): the small JSON files (config, summary, metrics,
evaluations, control) and the final EMA weights in float16 (RUN/checkpoints/latest/policy, ~1-2
MB; no optimiser state), for committing; it skips runs still training or not yet evaluated.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from moedp.cli import main as moedp
from moedp.commands import conditions as condition_grammar
from moedp.commands.export import add_arguments as add_export_arguments
from moedp.control.order import CONTEXTS, EXPERT_CHOICES
from moedp.policy.variants import VARIANTS as METHODS
from moedp.report.export import export_runs
from moedp.run_folder import CONTROL_FILE, LATEST, RunFolder
from moedp.sweep.auto_moe import BEST_FILE, SEARCH_FOLDER
from moedp.sweep.grid import ABLATION_VARIANTS, cell_dir
from moedp.training.resolve import read_set_file

VARIANTS = ["LE", *(name.removeprefix("moe_dp_") for name in ABLATION_VARIANTS)]  # paper Table V


def ensure_analyzed(run: Path, workers: int) -> None:
    """Skill scores on the demos + skill map (no videos): the ablation's specialisation columns and
    what `control` steers with."""
    analysis = RunFolder(run).analysis_dir
    if not (analysis / "analysis.json").exists() or not (analysis / "skill_map.json").exists():
        code = moedp(["analyze", "--run", str(run), "--workers", str(workers), "--overwrite"])
        if code:  # not an assert: `python -O` would skip the analysis itself
            raise SystemExit(code)


def sweep(args: argparse.Namespace, methods: list[str]) -> None:
    """The grid as one `moedp sweep` (Ray Tune, one trial per core). Periodic evaluation is costly
    on 2 cores: by default only the final one is run; every demo trains (no robomimic mask), as
    in every run in results/, so the tables stay comparable. MoE runs are analysed (the
    ablation's specialisation columns, and what `control` steers with)."""
    sets = [f"eval.every_epochs={args.eval_every}", "data.filter_key=null", *args.set]
    code = moedp(
        [
            "sweep",
            "--tasks",
            *args.tasks,
            "--methods",
            *methods,
            "--seeds",
            *map(str, args.seeds),
            "--root",
            str(args.root),
            "--data",
            str(args.data),
            "--demos",
            str(args.demos),
            "--preset",
            args.preset,
            "--episodes",
            str(args.episodes),
            "--condition",
            args.conditions,
            "--workers",
            str(args.workers),
            "--analyze",
            *[a for s in sets for a in ("--set", s)],
            *(["--num-cpus", str(args.num_cpus)] if args.num_cpus else []),
        ]
    )
    if code:
        raise SystemExit(code)


def table1(args: argparse.Namespace) -> None:
    sweep(args, args.methods)


def ablation(args: argparse.Namespace) -> None:
    # LE (both losses) is the plain moe_dp run; the others are moedp sweep's moe_dp_<variant>
    sweep(args, ["moe_dp" if v == "LE" else f"moe_dp_{v}" for v in args.variants])


def control(args: argparse.Namespace) -> None:
    """Steer each seed's table1 MoE-DP run through a commanded order (the run must exist)."""
    for task in args.tasks:
        for seed in args.seeds:
            run = cell_dir(args.root, task, "moe_dp", seed)
            if not RunFolder(run).summary_path.exists():
                raise SystemExit(
                    f"{run}: no trained MoE-DP run; run `table1 --tasks {task} --seeds {seed}` first"
                )
            ensure_analyzed(run, args.workers)
            suffix = "" if args.expert_choice == "shares" else f"-{args.expert_choice}"
            suffix += "" if args.context == "real" else f"-{args.context}-context"
            out = RunFolder(run).control_dir(f"{args.controller}-{args.order}{suffix}")
            if not (out / "control.json").exists():
                assert (
                    moedp(
                        [
                            "control",
                            "--run",
                            str(run),
                            "--controller",
                            args.controller,
                            "--order",
                            args.order,
                            "--episodes",
                            str(args.episodes),
                            "--workers",
                            str(args.workers),
                            "--checkpoint",
                            LATEST,
                            "--expert-choice",
                            args.expert_choice,
                            "--context",
                            args.context,
                            "--out",
                            str(out),
                        ]
                    )
                    == 0
                )
            summary = json.loads((out / CONTROL_FILE).read_text())["summary"]
            print(
                f"{task} seed{seed} {args.controller} {args.order}: "
                f"{summary['successes']}/{summary['episodes']}"
            )


# the in-run alternative starts from the defaults for a dataset without a Table 2 row (presets.DEFAULT_MOE)
ADAPTIVE = [
    "policy.moe.num_experts=16",
    "policy.moe.top_k=2",
    "policy.moe.load_balance_weight=0.1",
    "policy.moe.entropy_weight=0.01",
    "adaptive.every_steps=1000",
    "adaptive.prune_share=0.25",
    "adaptive.prune_until=0.5",
    "adaptive.target_entropy=0.2",
]  # docs/training.md, "adaptive.*"


def automoe(args: argparse.Namespace) -> None:
    """Issue #29's measurement, per task: the `--auto-moe` search (ROOT/search), the chosen settings
    trained and evaluated for every seed as table1 trains (ROOT/chosen/<task>/moe_dp/seed<k>), the
    in-run adaptive MoE likewise (ROOT/adaptive/...), each beside the paper's Table 2 setting (the
    table1 MoE-DP runs in --reference). Prints the comparison and the search's cost."""
    for task in args.tasks:
        search = args.root / "search"
        best = search / SEARCH_FOLDER / task / BEST_FILE
        if "chosen" in args.variants and not best.is_file():
            code = moedp(
                [
                    "sweep",
                    "--auto-moe",
                    "--tasks",
                    task,
                    "--seeds",
                    "0",
                    "--root",
                    str(search),
                    "--data",
                    str(args.data),
                    "--demos",
                    str(args.demos),
                    "--preset",
                    args.preset,
                    "--samples",
                    str(args.samples),
                    "--rung-steps",
                    str(args.rung_steps),
                    "--rungs",
                    str(args.rungs),
                    "--score-top",
                    str(args.score_top),
                    "--episodes",
                    str(args.score_episodes),
                    "--condition",
                    args.conditions,
                    "--set",
                    "data.valid_fraction=0.1",
                    *(["--num-cpus", str(args.num_cpus)] if args.num_cpus else []),
                ]
            )
            if code or not best.is_file():
                raise SystemExit(code or 1)
        chosen = read_set_file(best) if best.is_file() else []
        for variant, sets in (("chosen", chosen), ("adaptive", ADAPTIVE)):
            if variant not in args.variants:
                continue
            grid = argparse.Namespace(
                **{**vars(args), "tasks": [task], "root": args.root / variant, "set": [*sets, *args.set]}
            )
            sweep(grid, ["moe_dp"])
    print(automoe_summary(args))


def automoe_summary(args: argparse.Namespace) -> str:
    """The report's comparison (moedp.report.automoe): for every task in ROOT, not only --tasks, the
    Table 2 runs in --reference, the search's choice and the adaptive runs in ROOT, every seed
    evaluated so far, and the search's cost."""
    from moedp.report.automoe import automoe_markdown, read_automoe
    from moedp.report.runs import find

    reference = find([args.reference])[0] if args.reference.exists() else []
    return "\n".join(automoe_markdown(reference, read_automoe([args.root])))


def export(args: argparse.Namespace) -> None:
    """`moedp export`: the runs' small JSON files and float16 EMA weights, for committing."""
    print(export_runs(args.root, args.to, weight_seeds=args.weight_seeds).summary)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="experiment", required=True)
    t1 = sub.add_parser("table1", help="DP vs MoE-DP, nominal and disturbed (the paper's Table I)")
    t1.add_argument(
        "--methods",
        nargs="+",
        default=["moe_dp", "dp"],
        choices=list(METHODS),
        help="dp_mlp / dp_mlp_wide: the dense baselines (moedp train --help)",
    )
    ab = sub.add_parser(
        "ablation", help="MoE-DP auxiliary-loss variants LE / L / E / N (the paper's Table V)"
    )
    ab.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ct = sub.add_parser(
        "control", help="commanded subtask order on the table1 MoE-DP runs (the paper's Table IV)"
    )
    ct.add_argument("--order", required=True, help="e.g. red_cube,green_cube (see `moedp control --help`)")
    ct.add_argument("--controller", default="oracle", choices=["oracle", "vlm"])
    ct.add_argument("--expert-choice", default="shares", choices=list(EXPERT_CHOICES))
    ct.add_argument("--context", default="real", choices=list(CONTEXTS))
    am = sub.add_parser(
        "automoe", help="--auto-moe search and in-run adaptive MoE against Table 2 (issue #29)"
    )
    am.add_argument(
        "--reference",
        type=Path,
        default=Path("runs/cpu_lowdim"),
        help="root of the table1 MoE-DP runs with the paper's Table 2 settings",
    )
    am.add_argument(
        "--variants",
        nargs="+",
        default=["chosen", "adaptive"],
        choices=["chosen", "adaptive"],
        help="chosen: the search, then its settings; adaptive: the in-run adaptive MoE",
    )
    am.add_argument("--samples", type=int, default=16)
    am.add_argument("--rung-steps", type=int, default=2000)
    am.add_argument("--rungs", type=int, default=4)
    am.add_argument("--score-top", type=int, default=3)
    am.add_argument("--score-episodes", type=int, default=20)
    for p in (t1, ab, ct, am):
        p.add_argument("--tasks", nargs="+", required=True)
        p.add_argument("--seeds", nargs="+", type=int, default=[0])
        p.add_argument("--root", type=Path, default=Path("runs/cpu_lowdim"))
        p.add_argument("--workers", type=int, default=2)
        p.add_argument(
            "--episodes", type=int, default=10 if p is ct else 50, help="evaluation episodes per condition"
        )
    am.set_defaults(root=Path("runs/automoe"))
    for p in (t1, ab, am):
        p.add_argument("--data", type=Path, default=Path("data"))
        p.add_argument("--demos", type=int, default=100)
        p.add_argument(
            "--preset",
            default="cpu_lowdim",
            help="training preset; an image one (cpu_image) trains on <data>/<task>_image.hdf5",
        )
        p.add_argument(
            "--conditions",
            type=condition_grammar,
            default="both",
            help="nominal | disturbed | both, or a list such as nominal,disturbed:red_cube",
        )
        p.add_argument(
            "--eval-every", type=int, default=0, help="periodic evaluation every N epochs (0: final only)"
        )
        p.add_argument("--set", action="append", default=[], help="extra training overrides")
    ex = sub.add_parser("export", help="copy the runs' JSON files and float16 EMA weights for committing")
    for p in (t1, ab, am):
        p.add_argument(
            "--num-cpus",
            type=int,
            help="cores this grid's Ray may use (default: all; give 1 to run "
            "two grids side by side, one per core)",
        )
    add_export_arguments(ex)  # the options of `moedp export`, spelled there
    args = parser.parse_args()
    {"table1": table1, "ablation": ablation, "control": control, "automoe": automoe, "export": export}[
        args.experiment
    ](args)


if __name__ == "__main__":
    sys.exit(main())
