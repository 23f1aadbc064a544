"""Speed on this machine, in one run: the CLI's --help, batch-1 action chunks (the sampler's fast
path against the reference loop, side by side, in float32 and bf16), training steps of `cpu_lowdim`
and `cpu_image` DP and MoE-DP in float32 and bf16 (one thread and two), whole `moedp train` runs on a
real demo file against an older source tree, each beside the machine's load and one core's float32
and bf16 matrix-product rates measured in the same run. Figures only, no thresholds asserted;
docs/cpu_recipe.md quotes them.

    python benchmarks/bench_speed.py [--sections cli inference training threads train_cli] [--seconds 3]
        [--rounds 5] [--object-dim 30] [--src OTHER/src]
        [--dataset data/pick_two_cubes_image.hdf5 --baseline-src /tmp/old/src --train-steps 150]

`--src` times another source tree, e.g. `git archive main src | tar -x -C /tmp/old` before a
change: its training section against this one's, run one after the other.

Inference: `policy.fast_sampling = False` is the reference loop (a denoiser call and a diffusers
step per denoising step, as before the fast path); both paths are timed in alternating rounds,
DDIM-10, one thread, batch 1, and checked to give the same actions for the same noise. Wall time
is what a caller waits on this machine as loaded now; CPU time (the process's) is what a chunk
costs, which the other processes' share of the cores does not inflate. The fast path is then
profiled once more: its matrix products bound how fast a chunk with the same arithmetic can be.
Training: the trainer's step (forward, backward, fused AdamW, zero_grad, EMA update) on synthetic
batches of the preset's shapes; FLOPs counted with torch's FlopCounterMode (forward + backward).
train_cli: `moedp train --preset cpu_image` (eval off, one thread unless the row says two) for
--train-steps steps on --dataset, its steps/s read from metrics.jsonl (the logged windows after the
first), for --baseline-src (e.g. `git archive 9297cc1 src | tar -x -C /tmp/old`) and this tree in
alternating rounds; the baseline has no precision setting and runs as it always did. Its last two
rows swap the UNet for cpu_lowdim's MLP denoiser (256 x 3, SiLU): a change of recipe, not of code.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min) / {five:.2f} (5 min) on {os.cpu_count()} cores"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def sgemm_gflops(torch, n: int = 512, seconds: float = 2.0, dtype=None) -> float:
    """One core's matrix-product rate now (float32, or `dtype`), per second of this process's CPU
    time (best of short windows), so that other processes' share of the core does not count against it."""
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    best, end = 0.0, time.perf_counter() + seconds
    while time.perf_counter() < end:
        start = time.process_time()
        for _ in range(8):
            torch.mm(a, b)
        best = max(best, 8 * 2 * n**3 / max(time.process_time() - start, 1e-9) / 1e9)
    return best


def cli_section(src: Path) -> None:
    from moedp.cli import COMMANDS

    env = {**os.environ, "PYTHONPATH": str(src)}

    def seconds(args: list[str]) -> float:
        best = float("inf")
        for _ in range(3):
            start = time.perf_counter()
            subprocess.run([sys.executable, *args], env=env, check=True, stdout=subprocess.DEVNULL)
            best = min(best, time.perf_counter() - start)
        return best

    bare = seconds(["-c", "pass"])
    top = seconds(["-m", "moedp", "--help"])
    per_command = {name: seconds(["-m", "moedp", name, "--help"]) for name in COMMANDS}
    slowest = max(per_command, key=per_command.get)
    print(
        f"cli: `moedp --help` {top:.2f} s; slowest `moedp COMMAND --help`: {slowest} "
        f"{per_command[slowest]:.2f} s (all {len(per_command)} commands <= {per_command[slowest]:.2f} s); a "
        f"bare interpreter starts in {bare:.2f} s"
    )


def make_policy(torch, config, object_dim: int):
    import numpy as np

    from moedp.policy import DiffusionPolicy

    lowdim = {k: (object_dim if d < 0 else d) for k, d in config.encoder.lowdim.items()}
    config = dataclasses.replace(config, encoder=dataclasses.replace(config.encoder, lowdim=lowdim))
    torch.manual_seed(0)
    policy = DiffusionPolicy(config)
    stats = {k: {"min": -np.ones(d), "max": np.ones(d)} for k, d in lowdim.items()}
    stats["action"] = {"min": -np.ones(config.action_dim), "max": np.ones(config.action_dim)}
    policy.fit_normalizer(stats)
    return policy


def observation(torch, config, batch: int) -> dict:
    obs = {k: torch.randn(batch, config.n_obs_steps, d) for k, d in config.encoder.lowdim.items()}
    for camera in config.encoder.cameras:
        obs[camera] = torch.randint(
            0, 256, (batch, config.n_obs_steps, *config.encoder.image_size, 3), dtype=torch.uint8
        )
    return obs


def inference_configs(args):
    from moedp.policy import UnetConfig
    from moedp.training.presets import make_preset

    for method in ("dp", "moe_dp"):
        lowdim = make_preset("cpu_lowdim", args.task, method).policy
        yield (
            f"UNet (64,128,256) low-dim {method}",
            dataclasses.replace(lowdim, denoiser="unet", unet=UnetConfig(down_dims=(64, 128, 256))),
        )
        yield f"cpu_lowdim {method}", lowdim
        yield f"cpu_image {method}", make_preset("cpu_image", args.task, method).policy


def inference_section(torch, args) -> None:
    print(
        f"inference: batch 1, DDIM-10, 1 thread, median of {args.rounds} alternating rounds of "
        f"{args.calls} chunks per path; {load()}"
    )
    paths = [("reference fp32", False, "fp32"), ("fast fp32", True, "fp32"), ("fast bf16", True, "bf16")]
    for label, config in inference_configs(args):
        policy = make_policy(torch, config, args.object_dim).eval()
        paths_here = [p for p in paths if p[2] == "fp32" or hasattr(policy, "set_precision")]
        obs = observation(torch, policy.config, 1)
        noise = torch.randn(
            1, policy.config.horizon, policy.config.action_dim, generator=torch.Generator().manual_seed(0)
        )
        actions, wall, cpu = {}, {p: [] for p in paths_here}, {p: [] for p in paths_here}

        def use(path):
            policy.fast_sampling = path[1]
            if hasattr(policy, "set_precision"):
                policy.set_precision(path[2])

        for path in paths_here:
            use(path)
            actions[path] = policy.predict_action(obs, noise=noise).action_pred
            policy.predict_action(obs)  # warm-up (the fast path records its trunk here)
        for _ in range(args.rounds):
            for path in paths_here:
                use(path)
                start, start_cpu = time.perf_counter(), time.process_time()
                for _ in range(args.calls):
                    policy.predict_action(obs)
                wall[path].append((time.perf_counter() - start) / args.calls)
                cpu[path].append((time.process_time() - start_cpu) / args.calls)
        ref = paths_here[0]
        cells = []
        for path in paths_here:
            diff = (actions[path] - actions[ref]).abs().max().item()
            cells.append(
                f"{path[0]} {statistics.median(wall[path]) * 1e3:6.1f} ms wall / "
                f"{statistics.median(cpu[path]) * 1e3:6.1f} CPU "
                f"({statistics.median(cpu[ref]) / statistics.median(cpu[path]):3.1f}x)"
                + (f" max |action diff| {diff:.1e}" if path != ref else "")
            )
        print(f"  {label:32s} " + " | ".join(cells), flush=True)
        use(paths_here[1])
        products, profiled = matrix_product_share(torch, policy, obs, args.calls)
        print(
            f"  {'':32s} fast fp32 chunk profiled: matrix products "
            f"{products * 1e3:5.1f} of {profiled * 1e3:5.1f} ms",
            flush=True,
        )


PRODUCTS = {"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::matmul"}


def matrix_product_share(torch, policy, obs, calls: int) -> tuple[float, float]:
    """(seconds of matrix products, seconds of everything) per fast-path chunk, from the profiler's
    self CPU time: the products are a floor on the chunk that kernel fusion or fewer launches
    cannot lower (at batch 1 they read every weight once per denoising step)."""
    from torch.profiler import ProfilerActivity, profile

    policy.fast_sampling = True
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(calls):
            policy.predict_action(obs)
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    products = sum(e.self_cpu_time_total for e in events if e.key in PRODUCTS)
    return products / calls / 1e6, total / calls / 1e6


class TrainStep:
    """One trainer step (as Trainer.fit does it) on a fixed synthetic batch."""

    def __init__(
        self, torch, method: str, args, preset_name: str = "cpu_lowdim", precision: str = "fp32", edit=None
    ):
        """edit: PolicyConfig -> PolicyConfig, a change to the preset's policy (image_step_levers.py)."""
        from moedp.policy import EMA
        from moedp.training.presets import make_preset

        preset = make_preset(preset_name, args.task, method)
        self.torch, self.batch_size = torch, preset.optim.batch_size
        config = preset.policy if edit is None else edit(preset.policy)
        self.policy = make_policy(torch, config, args.object_dim).train()
        if hasattr(self.policy, "set_precision"):  # an older --src has no precision setting
            self.policy.set_precision(precision)
        config = self.policy.config
        self.batch = {
            "obs": observation(torch, config, self.batch_size),
            "action": torch.rand(self.batch_size, config.horizon, config.action_dim) * 2 - 1,
        }
        self.optimizer = torch.optim.AdamW(self.policy.parameters(), lr=preset.optim.lr, fused=True)
        self.ema = EMA(self.policy, power=preset.ema_power, max_decay=preset.ema_max_decay)
        self.parts = {k: [] for k in ("forward", "backward", "optimizer", "ema")}
        for _ in range(3):
            self()

    def __call__(self, record: bool = False) -> None:
        t0 = time.perf_counter()
        loss, _ = self.policy(self.batch)
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        t3 = time.perf_counter()
        self.ema.update(self.policy)
        t4 = time.perf_counter()
        if record:
            for key, value in zip(self.parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                value and self.parts[key].append(value)

    def flops(self) -> float:
        from torch.utils.flop_counter import FlopCounterMode

        with FlopCounterMode(display=False) as counter:
            loss, _ = self.policy(self.batch)
            loss.backward()
        self.optimizer.zero_grad(set_to_none=True)
        return counter.get_total_flops()


def steps_per_second(step: TrainStep, seconds: float, record: bool = False) -> tuple[float, float]:
    """(steps per wall second, steps per second of this process's CPU time)."""
    n, start, start_cpu = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - start < seconds:
        step(record)
        n += 1
    return n / (time.perf_counter() - start), n / (time.process_time() - start_cpu)


def training_section(torch, args, core_gflops: dict[str, float]) -> None:
    torch.set_num_threads(1)
    for preset in args.presets:
        steps = {
            (method, precision): TrainStep(torch, method, args, preset, precision)
            for method in ("dp", "moe_dp")
            for precision in args.precisions
        }
        seconds = args.seconds * (3 if preset == "cpu_image" else 1)  # a few image steps per window at least
        wall, cpu = {key: [] for key in steps}, {key: [] for key in steps}
        for _ in range(args.rounds):  # alternate, so all see the same load
            for key, step in steps.items():
                rate, rate_cpu = steps_per_second(step, seconds, record=True)
                wall[key].append(rate)
                cpu[key].append(rate_cpu)
        first = next(iter(steps.values()))
        print(
            f"training: {preset}, batch {first.batch_size}, 1 thread, median of {args.rounds} alternating "
            f"{seconds:.0f}-s windows; steps/s per wall second and per CPU second; {load()}"
        )
        medians = {}
        for (method, precision), step in steps.items():
            rate, rate_cpu = (
                statistics.median(wall[method, precision]),
                statistics.median(cpu[method, precision]),
            )
            medians[method, precision] = rate_cpu
            gflop = step.flops() / 1e9
            parts = ", ".join(f"{k} {statistics.median(v) * 1e3:.1f}" for k, v in step.parts.items())
            print(
                f"  {method:7s} {precision} {rate:6.2f} steps/s wall, {rate_cpu:6.2f} CPU "
                f"({1e3 / rate_cpu:6.1f} ms CPU; wall: {parts} ms) | {gflop:.2f} GFLOP/step -> "
                f"{gflop * rate_cpu:5.1f} GFLOP/s = {100 * gflop * rate_cpu / core_gflops[precision]:3.0f} % "
                f"of the core's {precision} matmul | {args.budget:,} steps: "
                f"{args.budget / rate_cpu / 60:5.1f} min of a core",
                flush=True,
            )
        for precision in args.precisions:
            print(
                f"  {precision}: MoE-DP / DP step time "
                f"{medians['dp', precision] / medians['moe_dp', precision]:.3f} (CPU time)"
            )
        if "fp32" in args.precisions and "bf16" in args.precisions:
            for method in ("dp", "moe_dp"):
                print(
                    f"  {method}: bf16 / fp32 steps/s "
                    f"{medians[method, 'bf16'] / medians[method, 'fp32']:.2f}x (CPU time)"
                )


def threads_section(torch, args) -> None:
    """A run alone on both cores against one: each preset's DP and MoE-DP step in each precision,
    1 and 2 intra-op threads in alternating windows (so both see the same load), medians."""
    for preset in args.presets:
        steps = {
            (method, precision): TrainStep(torch, method, args, preset, precision)
            for method in ("dp", "moe_dp")
            for precision in args.precisions
        }
        seconds = args.seconds * (3 if preset == "cpu_image" else 1)
        rates = {(key, threads): [] for key in steps for threads in (1, 2)}
        for _ in range(args.rounds):
            for key, step in steps.items():
                for threads in (1, 2):
                    torch.set_num_threads(threads)
                    rates[key, threads].append(steps_per_second(step, seconds)[0])
        torch.set_num_threads(1)
        print(
            f"threads: {preset} steps/s (wall) with 1 and 2 torch threads, median of {args.rounds} "
            f"alternating {seconds:.0f}-s windows; {load()}"
        )
        for method, precision in steps:
            one, two = (statistics.median(rates[(method, precision), t]) for t in (1, 2))
            print(
                f"  {method:7s} {precision} 1 thread {one:6.2f}, 2 threads {two:6.2f} steps/s "
                f"-> {two / one:.2f}x",
                flush=True,
            )


def train_runs(
    variants: list[tuple[str, Path, list[str]]], args_common: list[str], batch_size: int, rounds: int
) -> tuple[dict[str, float], dict[str, float]]:
    """Each (label, source tree, extra args) variant's `moedp train` run, in alternating rounds:
    (median steps/s from metrics.jsonl after its first logged window, median seconds of the whole command)."""
    import json
    import shutil
    import tempfile

    rates: dict[str, list[float]] = {label: [] for label, _, _ in variants}
    totals: dict[str, list[float]] = {label: [] for label, _, _ in variants}
    scratch = Path(tempfile.mkdtemp(prefix="bench_train_"))
    try:
        for round_ in range(rounds):
            for index, (label, src, extra) in enumerate(variants):
                out = scratch / f"round{round_}_variant{index}"
                start = time.perf_counter()
                subprocess.run(
                    [sys.executable, "-m", "moedp", "train", *args_common, "--out", str(out), *extra],
                    env={**os.environ, "PYTHONPATH": str(src)},
                    check=True,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
                totals[label].append(time.perf_counter() - start)
                lines = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
                logged = [m["train/samples_per_s"] for m in lines if "train/samples_per_s" in m][1:]
                rates[label].append(statistics.mean(logged) / batch_size)
                shutil.rmtree(out)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return (
        {k: statistics.median(v) for k, v in rates.items()},
        {k: statistics.median(v) for k, v in totals.items()},
    )


def train_cli_section(args) -> None:
    """`moedp train` itself on a real demo file: the baseline tree against this one (see the docstring)."""
    if args.dataset is None:
        raise SystemExit("--sections train_cli needs --dataset (a demo file with both cameras)")
    common = [
        "--dataset",
        str(args.dataset),
        "--preset",
        "cpu_image",
        "--policy",
        args.method,
        "--num-demos",
        "20",
        "--set",
        "eval.every_epochs=0",
        "--set",
        "log.every_steps=25",
        "--set",
        "log.tensorboard=false",
        "--max-train-steps",
        str(args.train_steps),
    ]
    variants = [
        ("this tree, fp32", args.src, ["--set", "threads=1", "--set", "precision=fp32"]),
        ("this tree, bf16", args.src, ["--set", "threads=1", "--set", "precision=bf16"]),
        (
            "this tree, bf16, no loader worker",
            args.src,
            ["--set", "threads=1", "--set", "precision=bf16", "--set", "data.num_workers=0"],
        ),
        ("this tree, bf16, 2 threads", args.src, ["--set", "threads=2", "--set", "precision=bf16"]),
    ]
    # cpu_lowdim's denoiser on the image encoder: the lever that is a change of recipe, not of code
    mlp: list[str] = []
    for setting in ("denoiser=mlp", "mlp.hidden_dim=256", "mlp.num_blocks=3", "mlp.activation=silu"):
        mlp += ["--set", f"policy.{setting}"]
    for threads in (1, 2):
        variants.append(
            (
                f"this tree, bf16, MLP denoiser, {threads} thread{'s' * (threads > 1)}",
                args.src,
                ["--set", f"threads={threads}", "--set", "precision=bf16", *mlp],
            )
        )
    if args.baseline_src is not None:
        variants.insert(0, (f"baseline {args.baseline_src}", args.baseline_src, ["--set", "threads=1"]))
    rates, totals = train_runs(variants, common, 32, args.train_rounds)
    print(
        f"train_cli: moedp train --preset cpu_image --policy {args.method} on {args.dataset}, "
        f"{args.train_steps} steps, eval off, median of {args.train_rounds} alternating rounds; steps/s from "
        f"metrics.jsonl after the first window; {load()}"
    )
    base = rates[variants[0][0]]
    for label, _, _ in variants:
        print(
            f"  {label:40s} {rates[label]:6.2f} steps/s ({1e3 / rates[label]:6.1f} ms a step) = "
            f"{rates[label] / base:4.2f}x the first row | whole command {totals[label]:5.0f} s",
            flush=True,
        )


def cadence_section(args) -> None:
    """600 DP `cpu_lowdim` steps on the first 4 demos of --lowdim-dataset (4-step epochs): the old tree
    saved `latest` at every epoch end, this one on the step interval with a time floor."""
    if args.lowdim_dataset is None:
        raise SystemExit("--sections cadence needs --lowdim-dataset (a low-dim demo file)")
    common = [
        "--dataset",
        str(args.lowdim_dataset),
        "--policy",
        "dp",
        "--preset",
        "cpu_lowdim",
        "--num-demos",
        "4",
        "--set",
        "data.filter_key=null",
        "--set",
        "threads=1",
        "--set",
        "log.every_steps=50",
        "--set",
        "log.tensorboard=false",
        "--set",
        "optim.batch_size=256",
        "--max-train-steps",
        "600",
    ]
    variants = [("this tree", args.src, [])]
    if args.baseline_src is not None:
        variants.append((f"baseline {args.baseline_src}", args.baseline_src, []))
    rates, _ = train_runs(variants, common, 256, args.train_rounds)
    print(
        f"cadence: 600 DP cpu_lowdim steps on 4 demos of {args.lowdim_dataset} (an epoch is a few steps), "
        f"median of {args.train_rounds} alternating rounds, steps/s from metrics.jsonl; {load()}"
    )
    for label, _, _ in variants:
        print(f"  {label:40s} {rates[label]:6.1f} steps/s", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--sections",
        nargs="+",
        default=["cli", "inference", "training", "threads"],
        choices=["cli", "inference", "training", "threads", "train_cli", "cadence"],
    )
    parser.add_argument("--lowdim-dataset", type=Path, help="cadence: a low-dim demo file")
    parser.add_argument(
        "--presets", nargs="+", default=["cpu_lowdim", "cpu_image"], help="training section's presets"
    )
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"])
    parser.add_argument("--dataset", type=Path, help="train_cli: a demo file with both cameras")
    parser.add_argument("--baseline-src", type=Path, help="train_cli: the source tree to compare against")
    parser.add_argument("--train-steps", type=int, default=150, help="train_cli: steps per run")
    parser.add_argument("--train-rounds", type=int, default=2, help="train_cli: alternating rounds")
    parser.add_argument("--method", default="moe_dp", help="train_cli: --policy")
    parser.add_argument(
        "--task", default="table_cleanup", help="task whose MoE settings (paper Table 2) are used"
    )
    parser.add_argument("--object-dim", type=int, default=30, help="size of the low-dim `object` vector")
    parser.add_argument("--seconds", type=float, default=3.0, help="training timing window")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds per comparison")
    parser.add_argument("--calls", type=int, default=5, help="action chunks per inference round")
    parser.add_argument("--budget", type=int, default=28_000, help="steps of a run, for its wall time")
    parser.add_argument(
        "--src",
        type=Path,
        default=SRC,
        help="source tree to time (default this checkout's src/), e.g. the code before a change",
    )
    args = parser.parse_args()
    if not (args.src / "moedp" / "cli.py").is_file():
        raise SystemExit(f"--src {args.src}: not a source tree (no moedp/cli.py under it)")
    sys.path.insert(0, str(args.src))

    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(f"moedp speed, {now}: {cpu_model()}, {os.cpu_count()} cores; {load()}; source {args.src}")
    if "cli" in args.sections:  # before torch is imported here
        cli_section(args.src)
    import torch

    torch.set_num_threads(1)
    core = {"fp32": sgemm_gflops(torch), "bf16": sgemm_gflops(torch, dtype=torch.bfloat16)}
    print(
        f"torch {torch.__version__}; one core's matmul (512^3): float32 {core['fp32']:.1f} GFLOP/s, "
        f"bf16 {core['bf16']:.1f} GFLOP/s"
    )
    if "inference" in args.sections:
        inference_section(torch, args)
    if "training" in args.sections:
        training_section(torch, args, core)
    if "threads" in args.sections:
        threads_section(torch, args)
    if "train_cli" in args.sections:
        train_cli_section(args)
    if "cadence" in args.sections:
        cadence_section(args)
    print(f"end: one core's sgemm {sgemm_gflops(torch):.1f} GFLOP/s; {load()}")


if __name__ == "__main__":
    main()
