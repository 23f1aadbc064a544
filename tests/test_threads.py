"""threads=auto: one thread while other processes use the cores, back to one when they start.

The busy processes are real; the tests only decide (no torch calls while they run: a torch
thread pool on cores that busy processes hold is what "auto" exists to avoid)."""

import subprocess
import sys
import time

import pytest

from moedp.training.config import TrainConfig, apply_overrides
from moedp.training.threads import ThreadChoice, available_cores, machine_busy_seconds

pytestmark = pytest.mark.skipif(machine_busy_seconds() is None, reason="needs Linux /proc/stat")


def start_busy_processes() -> list[subprocess.Popen]:
    """One busy-looping process per core."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(available_cores())]
    time.sleep(0.3)
    return procs


def stop(procs: list[subprocess.Popen]) -> None:
    for proc in procs:
        proc.kill()
        proc.wait()


def test_auto_takes_one_thread_when_other_processes_use_the_cores():
    procs = start_busy_processes()
    try:
        assert ThreadChoice("auto").start(sample_seconds=0.5) == 1
    finally:
        stop(procs)


def test_auto_falls_back_to_one_thread_once_others_need_a_core():
    choice = ThreadChoice("auto", cores=2)
    choice.threads = 2  # as start() chose on an idle machine
    choice._measure()
    procs = start_busy_processes()
    try:
        time.sleep(0.3)
        assert choice.check() == 1 and choice.threads == 1
    finally:
        stop(procs)
    assert choice.check() is None  # one way: it stays at 1


def test_a_fixed_number_is_used_as_given_and_never_changed():
    procs = start_busy_processes()
    try:
        choice = ThreadChoice(1)
        assert choice.start() == 1 and choice.check() is None
        assert ThreadChoice(None).start() is None  # torch's default, untouched
    finally:
        stop(procs)


def test_threads_setting_is_checked():
    config = apply_overrides(TrainConfig(task="t").to_dict(), ["threads=auto"], TrainConfig)
    assert TrainConfig.from_dict(config).threads == "auto"
    assert TrainConfig.from_dict(apply_overrides(TrainConfig(task="t").to_dict(), ["threads=2"], TrainConfig)).threads == 2
    for bad in (0, "many", 1.5):
        with pytest.raises(ValueError, match="threads must be"):
            TrainConfig(task="t", threads=bad)
