"""threads=auto: one thread while other processes use the cores, back to one when they start.

The busy processes are real. Each scenario runs in a small fresh interpreter (moedp.training.threads
imports nothing heavy) that starts and kills its own busy loops, so the test process itself never
shares the cores with them."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from moedp.training.config import TrainConfig, apply_overrides
from moedp.training.threads import machine_busy_seconds

pytestmark = pytest.mark.skipif(machine_busy_seconds() is None, reason="needs Linux /proc/stat")
SRC = Path(__file__).resolve().parents[1] / "src"

SCENARIO = """
import json, subprocess, sys, time
SPIN = float(sys.argv[1])
from moedp.training.threads import ThreadChoice, available_cores

def busy():
    # Each loop says when it is spinning (an interpreter can take a second to start under load)
    # and ends by itself after SPIN s, so nothing depends on killing them. They spin at nice 19,
    # so that this process is scheduled at once to measure them (niced CPU time is still other
    # processes' use), and start at the normal priority. CI once measured only after they had
    # ended: the suite ran at SCHED_FIFO 99 then (SVT-AV1 had set it, see helpers.scheduling_kept),
    # and a real-time loop never yields its core.
    code = ("import os, time\\nprint('spinning', flush=True)\\nos.nice(19)\\n"
            f"end = time.time() + {SPIN}\\nwhile time.time() < end: pass")
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
             for _ in range(available_cores())]
    for proc in procs:
        proc.stdout.readline()
    return procs

def spinning(procs):
    return all(proc.poll() is None for proc in procs)

def wait_for(procs):
    for proc in procs:
        proc.wait()
        proc.stdout.close()

out = {}
procs = busy()
try:
    out["auto_while_busy"] = ThreadChoice("auto").start(sample_seconds=0.5)
    out["spinning"] = [spinning(procs)]
    fixed = ThreadChoice(1)
    out["fixed"] = [fixed.start(), fixed.check()]
    out["default"] = ThreadChoice(None).start()
finally:
    wait_for(procs)
choice = ThreadChoice("auto", cores=2)
choice.threads = 2  # as start() chose on an idle machine
choice._measure()
procs = busy()
try:
    time.sleep(0.3)
    out["fallback"] = [choice.check(), choice.threads]
    out["spinning"].append(spinning(procs))
finally:
    wait_for(procs)
out["after_fallback"] = choice.check()
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def decisions() -> dict:
    # The decisions only say something if the loops were still spinning when they were measured;
    # on a slow machine a scenario can miss them, so it runs again with longer loops.
    for spin in (5, 15, 30):
        result = subprocess.run(
            [sys.executable, "-c", textwrap.dedent(SCENARIO), str(spin)],
            capture_output=True,
            text=True,
            timeout=60 + 2 * spin,
            env={"PYTHONPATH": str(SRC), "PATH": "/usr/bin:/bin"},
        )
        assert result.returncode == 0, result.stderr
        out = json.loads(result.stdout)
        if all(out["spinning"]):
            return out
    pytest.fail(f"the busy loops had ended before they were measured, even when spinning {spin} s")


def test_auto_takes_one_thread_when_other_processes_use_the_cores(decisions):
    assert decisions["auto_while_busy"] == 1


def test_auto_falls_back_to_one_thread_once_others_need_a_core(decisions):
    assert decisions["fallback"] == [1, 1]
    assert decisions["after_fallback"] is None  # one way: it stays at 1


def test_a_fixed_number_is_used_as_given_and_never_changed(decisions):
    assert decisions["fixed"] == [1, None]
    assert decisions["default"] is None  # torch's default, untouched


def test_threads_setting_is_checked():
    config = apply_overrides(TrainConfig(task="t").to_dict(), ["threads=auto"], TrainConfig)
    assert TrainConfig.from_dict(config).threads == "auto"
    assert (
        TrainConfig.from_dict(
            apply_overrides(TrainConfig(task="t").to_dict(), ["threads=2"], TrainConfig)
        ).threads
        == 2
    )
    for bad in (0, "many", 1.5):
        with pytest.raises(ValueError, match="threads must be"):
            TrainConfig(task="t", threads=bad)
