"""Copy two trained runs' EMA policies into the package as `moedp demo`'s bundled weights.

    python scripts/bundle_demo_weights.py --dp runs/cpu_lowdim/pick_two_cubes/dp/seed0 \
        --moe-dp runs/cpu_lowdim/pick_two_cubes/moe_dp/seed0

Float tensors are stored as float16 (half the size; `from_pretrained` casts them back to the
model's float32 when loading). Writes src/moedp/demo_weights/<task>/{dp,moe_dp}/ and a README
with where they came from and how they evaluated.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from moedp.report.export import save_half_weights
from moedp.run_folder import RunFolder

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "moedp" / "demo_weights"


def bundle(run: Path, out: Path) -> dict:
    folder = RunFolder(run)
    save_half_weights(run, out)
    run_config = folder.read_config()
    summary = json.loads(folder.summary_path.read_text())
    final = folder.eval_root / "final" / "eval.json"
    evaluation = json.loads(final.read_text()) if final.is_file() else None
    return {
        "run": str(run),
        "task": run_config["task"],
        "preset": run_config["preset"],
        "seed": run_config["seed"],
        "steps": summary["step"],
        "final_eval": {c: s["success_rate"] for c, s in evaluation["summary"].items()} if evaluation else {},
        "recovered": {
            c: (sum(bool(e["recovered"]) for e in fired), len(fired))
            for c in (evaluation["conditions"] if evaluation else [])
            if (
                fired := [
                    e
                    for e in evaluation["episodes"]
                    if e["condition"] == c and e.get("recovered") is not None
                ]
            )
        },
        "weights": evaluation["settings"].get("weights", "float32 EMA weights") if evaluation else None,
        "episodes": evaluation["settings"]["episodes_per_condition"] if evaluation else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--dp", type=Path, required=True)
    parser.add_argument("--moe-dp", type=Path, required=True)
    args = parser.parse_args()
    info = {}
    for name, run in (("dp", args.dp), ("moe_dp", args.moe_dp)):
        task = json.loads((run / "config.json").read_text())["task"]
        info[name] = bundle(run, PACKAGE / task / name)
    lines = [
        "# Bundled demo weights",
        "",
        "Small low-dim policies for `moedp demo`, trained by the project (EMA weights of the final",
        "checkpoint, stored as float16). Regenerate with `scripts/bundle_demo_weights.py`.",
        "",
        "| policy | task | preset | seed | steps | final evaluation "
        "(success) | recovered (of fired) | evaluated on |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, i in info.items():
        rates = ", ".join(f"{c} {100 * r:.0f}%" for c, r in i["final_eval"].items())
        recovered = ", ".join(f"{done}/{fired}" for done, fired in i["recovered"].values()) or "–"
        lines.append(
            f"| {name} | {i['task']} | {i['preset']} | {i['seed']} | {i['steps']} | "
            f"{rates} ({i['episodes']} episodes each) | {recovered} | {i['weights']} |"
        )
    lines += [
        "",
        "Evaluation seed 0 with per-episode noise: `moedp demo`'s episodes are that evaluation's first "
        "ones, the same scenes and noise (their scene seeds are in the demo's results.json).",
    ]
    (PACKAGE / "README.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
