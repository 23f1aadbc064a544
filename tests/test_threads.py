"""threads=auto: one thread while other processes use the cores, back to one when they start."""

import subprocess
import sys
import time

import pytest
import torch

from moedp.training.config import TrainConfig, apply_overrides
from moedp.training.threads import ThreadChoice, available_cores, machine_busy_seconds

pytestmark = pytest.mark.skipif(machine_busy_seconds() is None, reason="needs Linux /proc/stat")


@pytest.fixture
def busy_cores():
    """One busy-looping process per core, for as long as the test runs."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(available_cores())]
    time.sleep(0.3)
    yield
    for proc in procs:
        proc.kill()
        proc.wait()


@pytest.fixture(autouse=True)
def keep_torch_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_auto_takes_one_thread_when_other_processes_use_the_cores(busy_cores):
    choice = ThreadChoice("auto")
    assert choice.start(sample_seconds=0.5) == 1 and torch.get_num_threads() == 1


def test_auto_falls_back_to_one_thread_once_others_need_a_core():
    choice = ThreadChoice("auto", cores=2)
    choice.threads = 2  # as start() chose on an idle machine
    torch.set_num_threads(2)
    choice._measure()
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(available_cores())]
    try:
        time.sleep(0.6)
        assert choice.check() == 1
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()
    assert torch.get_num_threads() == 1 and choice.threads == 1
    assert choice.check() is None  # one way: it stays at 1


def test_a_fixed_number_is_used_as_given_and_never_changed(busy_cores):
    choice = ThreadChoice(1)
    assert choice.start() == 1 and choice.check() is None
    assert ThreadChoice(None).start() is None  # torch's default, untouched


def test_threads_setting_is_checked():
    config = apply_overrides(TrainConfig(task="t").to_dict(), ["threads=auto"], TrainConfig)
    assert TrainConfig.from_dict(config).threads == "auto"
    assert TrainConfig.from_dict(apply_overrides(TrainConfig(task="t").to_dict(), ["threads=2"], TrainConfig)).threads == 2
    for bad in (0, "many", 1.5):
        with pytest.raises(ValueError, match="threads must be"):
            TrainConfig(task="t", threads=bad)
