"""Arithmetic precision of the policy's networks: `fp32`, `bf16`, or `auto` (bf16 where the hardware
computes it natively, else fp32).

`bf16` runs the encoder, the MoE / dense layer's experts and the denoiser under `torch.autocast` with
bfloat16: their matrix products and convolutions in bf16, everything autocast keeps in float32 in
float32. What stays float32 whatever the precision: the weights themselves (master weights), the
optimiser state, the EMA copy, the normaliser, the router (its softmax and top-k choose the experts, and
feed the two auxiliary losses), every loss and its reduction, and the diffusion schedulers' arithmetic
(noising in training, the DDPM / DDIM updates in sampling).

Native bf16: an x86 CPU with the `avx512_bf16` or `amx_bf16` flag (matrix products 4.5-5x faster than
float32 on this project's EPYC machines, docs/cpu_recipe.md); a CUDA device that reports bf16 support.
Elsewhere bf16 is emulated and slower than float32, so `auto` chooses fp32 there.
"""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path

from moedp.errors import ConfigError

# torch is imported inside the functions: the commands read PRECISIONS for their --help without it
PRECISIONS = ("auto", "fp32", "bf16")
PRECISION_HELP = (
    "the policy's arithmetic: fp32 (default), bf16, or auto (bf16 on a GPU that has it; fp32 on a "
    "CPU, where sampling in fp32 is faster)"
)
AUTO = "auto"
CPU_BF16_FLAGS = ("avx512_bf16", "amx_bf16")
CPUINFO = "/proc/cpuinfo"


class PrecisionError(ConfigError):
    """A precision name that is not one of PRECISIONS."""


@functools.lru_cache(maxsize=None)
def cpu_bf16_flags(cpuinfo: str = CPUINFO) -> tuple[str, ...]:
    """The CPU flags of CPU_BF16_FLAGS this machine reports (empty where /proc/cpuinfo is absent)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return ()
    flags = set()
    for line in text.splitlines():
        if line.startswith("flags"):
            flags |= set(line.partition(":")[2].split())
    return tuple(f for f in CPU_BF16_FLAGS if f in flags)


def native_bf16(device, cpuinfo: str = CPUINFO) -> tuple[bool, str]:
    """(does `device` (a torch.device or its name) compute bf16 natively, why: a few words naming the
    flag or the device)."""
    import torch

    device = torch.device(device)
    if device.type == "cuda":
        if torch.cuda.is_available() and torch.cuda.is_bf16_supported():
            return True, f"{torch.cuda.get_device_name(device)} supports bf16"
        return False, "this CUDA device has no bf16 support"
    if device.type == "cpu":
        flags = cpu_bf16_flags(cpuinfo)
        if flags:
            return True, f"CPU flag {flags[0]}"
        return False, f"the CPU has neither {' nor '.join(CPU_BF16_FLAGS)}"
    return False, f"no native bf16 known for device type {device.type!r}"


def default_device() -> str:
    """Where a policy runs when no device is named: the GPU if there is one."""
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def check_precision(name: str) -> str:
    if name not in PRECISIONS:
        raise PrecisionError(f"precision must be one of {', '.join(PRECISIONS)}, got {name!r}")
    return name


def resolve_precision(
    name: str, device, cpuinfo: str = CPUINFO, purpose: str = "training"
) -> tuple[str, str]:
    """`name` (auto | fp32 | bf16) -> (fp32 | bf16, a one-line note saying what was chosen and why).

    purpose "inference": `auto` stays fp32 on a CPU whatever its flags, because the sampler's fp32 fast
    path (torch.jit-recorded, policy/sampling.py) beats bf16 under autocast at the batch sizes of a rollout
    (batch 1, CPU time per chunk: cpu_lowdim 1.8 vs 4.8 ms, cpu_image 28 vs 41 ms; docs/cpu_recipe.md)."""
    check_precision(name)
    native, why = native_bf16(device, cpuinfo)
    if name == AUTO:
        import torch

        if purpose == "inference" and torch.device(device).type == "cpu":
            return "fp32", "precision=auto: fp32 (sampling on a CPU: the fp32 fast path is faster than bf16)"
        chosen = "bf16" if native else "fp32"
        return chosen, f"precision=auto: {chosen} ({why})"
    if name == "bf16" and not native:
        return name, f"precision=bf16 although {why}: emulated, likely slower than fp32"
    return name, f"precision={name}"


def apply_precision(policy, name: str, device) -> str:
    """Resolve `name` for sampling on `device`, set it on `policy` (a DiffusionPolicy); the note of
    resolve_precision."""
    chosen, note = resolve_precision(name, device, purpose="inference")
    policy.set_precision(chosen)
    return note


def autocast(precision: str, device):
    """The context the networks run in: bf16 autocast for `bf16`, nothing for `fp32`."""
    import torch

    if precision == "bf16":
        return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def full_precision(device):
    """A block that runs in float32 inside a bf16 autocast region (the router, the losses)."""
    import torch

    return torch.autocast(torch.device(device).type, enabled=False)
