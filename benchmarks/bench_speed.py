"""Speed on this machine, in one run: the CLI's --help, batch-1 action chunks (the sampler's fast
path against the reference loop, side by side), training steps of `cpu_lowdim` DP and MoE-DP (one
thread and two), each beside the machine's load and the sgemm rate of one core measured in the
same run. Figures only, no thresholds asserted; docs/cpu_recipe.md quotes them.

    python benchmarks/bench_speed.py [--sections cli inference training threads] [--seconds 3]
        [--rounds 5] [--object-dim 30] [--src OTHER/src]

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


def sgemm_gflops(torch, n: int = 512, seconds: float = 2.0) -> float:
    """One core's float32 matrix-product rate now, per second of this process's CPU time (best of
    short windows), so that other processes' share of the core does not count against it."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    best, end = 0.0, time.perf_counter() + seconds
    while time.perf_counter() < end:
        start = time.process_time()
        for _ in range(8):
            torch.mm(a, b)
        best = max(best, 8 * 2 * n ** 3 / max(time.process_time() - start, 1e-9) / 1e9)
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
    print(f"cli: `moedp --help` {top:.2f} s; slowest `moedp COMMAND --help`: {slowest} {per_command[slowest]:.2f} s "
          f"(all {len(per_command)} commands <= {per_command[slowest]:.2f} s); a bare interpreter starts in {bare:.2f} s")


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
        obs[camera] = torch.randint(0, 256, (batch, config.n_obs_steps, *config.encoder.image_size, 3), dtype=torch.uint8)
    return obs


def inference_configs(args):
    from moedp.policy import UnetConfig
    from moedp.training.presets import make_preset

    for method in ("dp", "moe_dp"):
        lowdim = make_preset("cpu_lowdim", args.task, method).policy
        yield f"UNet (64,128,256) low-dim {method}", dataclasses.replace(lowdim, denoiser="unet", unet=UnetConfig(down_dims=(64, 128, 256)))
        yield f"cpu_lowdim {method}", lowdim
        yield f"cpu_image {method}", make_preset("cpu_image", args.task, method).policy


def inference_section(torch, args) -> None:
    print(f"inference: batch 1, DDIM-10, 1 thread, median of {args.rounds} alternating rounds of "
          f"{args.calls} chunks per path; {load()}")
    for label, config in inference_configs(args):
        policy = make_policy(torch, config, args.object_dim).eval()
        obs = observation(torch, policy.config, 1)
        actions, wall, cpu = {}, {False: [], True: []}, {False: [], True: []}
        for fast in (False, True):
            policy.fast_sampling = fast
            actions[fast] = policy.predict_action(obs, generator=torch.Generator().manual_seed(0)).action_pred
            policy.predict_action(obs)  # warm-up (the fast path records its trunk here)
        for _ in range(args.rounds):
            for fast in (False, True):
                policy.fast_sampling = fast
                start, start_cpu = time.perf_counter(), time.process_time()
                for _ in range(args.calls):
                    policy.predict_action(obs)
                wall[fast].append((time.perf_counter() - start) / args.calls)
                cpu[fast].append((time.process_time() - start_cpu) / args.calls)
        old, new = statistics.median(wall[False]), statistics.median(wall[True])
        old_cpu, new_cpu = statistics.median(cpu[False]), statistics.median(cpu[True])
        diff = (actions[True] - actions[False]).abs().max().item()
        products, profiled = matrix_product_share(torch, policy, obs, args.calls)
        print(f"  {label:32s} wall: reference {old * 1e3:6.1f} ms, fast {new * 1e3:6.1f} ms -> {old / new:4.1f}x | "
              f"CPU time: {old_cpu * 1e3:6.1f} -> {new_cpu * 1e3:6.1f} ms -> {old_cpu / new_cpu:4.1f}x | "
              f"same noise: max |action difference| {diff:.1e}", flush=True)
        print(f"  {'':32s} fast chunk profiled: matrix products {products * 1e3:5.1f} of {profiled * 1e3:5.1f} ms; "
              f"with the same products and nothing else, at most {old_cpu / products:3.1f}x the reference", flush=True)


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

    def __init__(self, torch, method: str, args):
        from moedp.policy import EMA
        from moedp.training.presets import make_preset

        preset = make_preset("cpu_lowdim", args.task, method)
        self.torch, self.batch_size = torch, preset.optim.batch_size
        self.policy = make_policy(torch, preset.policy, args.object_dim).train()
        config = self.policy.config
        self.batch = {"obs": observation(torch, config, self.batch_size),
                      "action": torch.rand(self.batch_size, config.horizon, config.action_dim) * 2 - 1}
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


def training_section(torch, args, core_gflops: float) -> None:
    torch.set_num_threads(1)
    steps = {method: TrainStep(torch, method, args) for method in ("dp", "moe_dp")}
    wall, cpu = {method: [] for method in steps}, {method: [] for method in steps}
    for _ in range(args.rounds):  # alternate, so both see the same load
        for method, step in steps.items():
            rate, rate_cpu = steps_per_second(step, args.seconds, record=True)
            wall[method].append(rate)
            cpu[method].append(rate_cpu)
    print(f"training: cpu_lowdim, batch {steps['dp'].batch_size}, 1 thread, median of {args.rounds} alternating "
          f"{args.seconds:.0f}-s windows; steps/s per wall second and per CPU second; {load()}")
    medians = {}
    for method, step in steps.items():
        rate, rate_cpu = statistics.median(wall[method]), statistics.median(cpu[method])
        medians[method] = rate_cpu
        gflop = step.flops() / 1e9
        parts = ", ".join(f"{k} {statistics.median(v) * 1e3:.1f}" for k, v in step.parts.items())
        print(f"  {method:7s} {rate:6.2f} steps/s wall, {rate_cpu:6.2f} CPU ({1e3 / rate_cpu:5.1f} ms CPU; wall: {parts} ms) "
              f"| {gflop:.2f} GFLOP/step -> {gflop * rate_cpu:5.1f} GFLOP/s = {100 * gflop * rate_cpu / core_gflops:3.0f} % "
              f"of the core's sgemm | {args.budget:,} steps: {args.budget / rate_cpu / 60:5.1f} min of a core", flush=True)
    print(f"  MoE-DP / DP step time: {medians['dp'] / medians['moe_dp']:.3f} (CPU time), "
          f"{statistics.median(wall['dp']) / statistics.median(wall['moe_dp']):.3f} (wall)")


def threads_section(torch, args) -> None:
    steps = {method: TrainStep(torch, method, args) for method in ("dp", "moe_dp")}
    print(f"threads: cpu_lowdim steps/s with 1 and 2 torch threads, alternating {args.seconds:.0f}-s windows; {load()}")
    for method, step in steps.items():
        rate = {}
        for threads in (1, 2):
            torch.set_num_threads(threads)
            rate[threads] = steps_per_second(step, args.seconds)[0]
        print(f"  {method:7s} 1 thread {rate[1]:6.2f}, 2 threads {rate[2]:6.2f} steps/s -> {rate[2] / rate[1]:.2f}x", flush=True)
    torch.set_num_threads(1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sections", nargs="+", default=["cli", "inference", "training", "threads"],
                        choices=["cli", "inference", "training", "threads"])
    parser.add_argument("--task", default="table_cleanup", help="task whose MoE settings (paper Table 2) are used")
    parser.add_argument("--object-dim", type=int, default=30, help="size of the low-dim `object` vector")
    parser.add_argument("--seconds", type=float, default=3.0, help="training timing window")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds per comparison")
    parser.add_argument("--calls", type=int, default=5, help="action chunks per inference round")
    parser.add_argument("--budget", type=int, default=28_000, help="steps of a run, for its wall time")
    parser.add_argument("--src", type=Path, default=SRC,
                        help="source tree to time (default this checkout's src/), e.g. the code before a change")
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
    core = sgemm_gflops(torch)
    print(f"torch {torch.__version__}; one core's sgemm (512^3, float32): {core:.1f} GFLOP/s")
    if "inference" in args.sections:
        inference_section(torch, args)
    if "training" in args.sections:
        training_section(torch, args, core)
    if "threads" in args.sections:
        threads_section(torch, args)
    print(f"end: one core's sgemm {sgemm_gflops(torch):.1f} GFLOP/s; {load()}")


if __name__ == "__main__":
    main()
