"""How many torch threads a training run uses: a fixed number, or "auto" (what the machine has free).

On a 2-core CPU the networks of `cpu_lowdim` are small (256-512-row matrix products): a second
thread makes a run alone 1.2-1.4x faster, but when another process wants a core the threads
wait on each other and the run falls to a few percent of its one-thread rate (docs/cpu_recipe.md).
So "auto" takes 2 threads only when the rest of the machine is idle, watches the other
processes' CPU use while it trains, and goes back to 1 thread for good once they need a core.
A run's losses are bitwise reproducible only at a fixed thread count (reductions split differently).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

AUTO = "auto"
AUTO_MAX_THREADS = 2  # measured on 2 cores; more threads for these small products were not measured
OTHERS_BUSY_CORES = 0.5  # other processes' use at which "auto" stays at (or falls back to) 1 thread
CLOCK_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def available_cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def machine_busy_seconds() -> float | None:
    """CPU seconds all processes have used since boot (Linux /proc/stat), None elsewhere."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
    except OSError:
        return None
    ticks = [int(v) for v in fields]
    idle = ticks[3] + (ticks[4] if len(ticks) > 4 else 0)  # idle + iowait
    return (sum(ticks[:8]) - idle) / CLOCK_TICKS  # user..steal; guest time is inside user already


class ThreadChoice:
    """The thread count of one run. `setting`: a positive int (fixed), None (torch's default,
    untouched) or "auto". `start()` once before training, `check()` every so often; the caller
    applies the count (`torch.set_num_threads`), so that deciding touches no torch state."""

    def __init__(self, setting: int | str | None, cores: int | None = None):
        self.setting, self.cores = setting, cores or available_cores()
        self.threads: int | None = setting if isinstance(setting, int) else None
        self._mark: tuple[float, float, float] | None = None  # (wall, machine busy, own CPU) seconds

    def start(self, sample_seconds: float = 0.5) -> int | None:
        """The count to train with (None: leave torch's default)."""
        if self.setting == AUTO:
            others = self._others_busy_cores(sample=sample_seconds)
            idle = others is not None and others < OTHERS_BUSY_CORES
            self.threads = min(self.cores, AUTO_MAX_THREADS) if idle else 1
        return self.threads

    def check(self) -> int | None:
        """For "auto" at more than one thread: 1 if other processes now use a core (and 1 it
        stays for the rest of the run), else None."""
        if self.setting != AUTO or not self.threads or self.threads == 1:
            return None
        others = self._others_busy_cores()
        if others is None or others < OTHERS_BUSY_CORES:
            return None
        self.threads = 1
        return 1

    def _others_busy_cores(self, sample: float = 0.0) -> float | None:
        """Cores other processes kept busy since the last call (or over `sample` seconds)."""
        if sample:
            self._mark = None
            self._measure()
            time.sleep(sample)
        previous, now = self._mark, self._measure()
        if previous is None or now is None:
            return None
        wall, busy, own = (b - a for a, b in zip(previous, now))
        return max(0.0, busy - own) / wall if wall > 0 else None

    def _measure(self) -> tuple[float, float, float] | None:
        busy = machine_busy_seconds()
        mark = None if busy is None else (time.perf_counter(), busy, time.process_time())
        self._mark = mark
        return mark
