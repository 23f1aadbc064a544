"""Progress of long loops (training steps, collected demos, evaluation episodes): a tqdm bar on a
terminal, plain periodic lines when stderr is a file or a pipe (a log, a batch job, Ray), where a
bar's carriage returns would fill the log with thousands of redrawn lines.

    bar = progress_bar(total=4000, initial=0, desc="train", unit="step")
    bar.update(1); bar.set_postfix(loss="0.0123", refresh=False); bar.close()
    progress_write("a note")   # above the bar on a terminal, a plain line otherwise

A plain line (every MOEDP_PROGRESS_SECONDS, default 30 s, and once at the end):

    train: 1200/4000 step (30%), 12.5 step/s, 3m44s left, loss=0.0123, epoch=3
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

PROGRESS_SECONDS_ENV = "MOEDP_PROGRESS_SECONDS"
DEFAULT_PROGRESS_SECONDS = 30.0


def is_terminal() -> bool:
    """Whether progress goes to a terminal (stderr, where tqdm draws)."""
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced or closed stderr
        return False


def progress_every_seconds() -> float:
    """Seconds between two plain progress lines: $MOEDP_PROGRESS_SECONDS, else 30."""
    try:
        seconds = float(os.environ.get(PROGRESS_SECONDS_ENV, DEFAULT_PROGRESS_SECONDS))
    except ValueError:
        return DEFAULT_PROGRESS_SECONDS
    return seconds if seconds >= 0 else DEFAULT_PROGRESS_SECONDS


def progress_bar(
    total: int | None = None,
    initial: int = 0,
    desc: str = "",
    unit: str = "it",
    disable: bool = False,
    **tqdm_options: Any,
):
    """A tqdm bar on a terminal, else a `PlainProgress` with the same update / set_postfix / close."""
    if not disable and is_terminal():
        from tqdm import tqdm

        return tqdm(total=total, initial=initial, desc=desc, unit=unit, dynamic_ncols=True, **tqdm_options)
    return PlainProgress(total=total, initial=initial, desc=desc, unit=unit, disable=disable)


def progress_write(text: str) -> None:
    """One line for the person watching: above a running bar on a terminal (tqdm.write), else on stderr."""
    if is_terminal():
        from tqdm import tqdm

        tqdm.write(text, file=sys.stderr)
    else:
        print(text, file=sys.stderr, flush=True)


class PlainProgress:
    """tqdm's update / set_postfix / close, written as one plain line every few seconds."""

    def __init__(
        self,
        total: int | None = None,
        initial: int = 0,
        desc: str = "",
        unit: str = "it",
        disable: bool = False,
        every_seconds: float | None = None,
        stream=None,
    ):
        self.total, self.n, self.desc, self.unit, self.disable = total, initial, desc, unit, disable
        self.every = progress_every_seconds() if every_seconds is None else every_seconds
        self.stream = stream
        self.postfix: dict[str, Any] = {}
        self._start_n = initial
        self._started = self._last = time.monotonic()
        self._said_n: int | None = None
        self._due = False  # a line is due, waiting for this step's set_postfix
        self._closed = False

    def update(self, n: int | float = 1) -> None:
        if self._due:
            self._say()
        self.n += n
        if not self.disable and time.monotonic() - self._last >= self.every:
            if self.postfix:  # the loop sets this step's postfix right after update(): say it then
                self._due = True
            else:
                self._say()

    def set_postfix(self, ordered_dict: dict | None = None, refresh: bool = True, **kwargs: Any) -> None:
        self.postfix = {**(ordered_dict or {}), **kwargs}
        if self._due:
            self._say()

    def close(self) -> None:
        if not self._closed and not self.disable and self._said_n != self.n and self.n != self._start_n:
            self._say()
        self._closed = True

    def line(self) -> str:
        elapsed = max(time.monotonic() - self._started, 1e-9)
        rate = (self.n - self._start_n) / elapsed
        done = f"{self.n:g}/{self.total:g}" if self.total else f"{self.n:g}"
        parts = [
            f"{self.desc + ': ' if self.desc else ''}{done} {self.unit}"
            + (f" ({self.n / self.total:.0%})" if self.total else "")
        ]
        parts.append(f"{rate:.3g} {self.unit}/s")
        if self.total and rate > 0 and self.n < self.total:
            parts.append(f"{_duration((self.total - self.n) / rate)} left")
        parts += [f"{k}={v}" for k, v in self.postfix.items()]
        return ", ".join(parts)

    def _say(self) -> None:
        print(self.line(), file=self.stream or sys.stderr, flush=True)
        self._said_n, self._last, self._due = self.n, time.monotonic(), False

    def __enter__(self) -> PlainProgress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes}m{seconds:02d}s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m"
