import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

# The test models are tiny: intra-op threads only add synchronisation, and on a busy 2-core
# machine two spinning threads made a training step 12x slower (measured).
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def scheduling_unchanged():
    """A test must leave the process on the scheduling policy it found: a real-time policy
    (SVT-AV1 sets SCHED_FIFO 99 as root) is inherited by every later test and child process."""
    if not hasattr(os, "sched_getscheduler"):
        yield
        return
    before = os.sched_getscheduler(0)
    yield
    after = os.sched_getscheduler(0)
    assert after == before, (
        f"this test moved the test process from scheduling policy {before} to {after} "
        "(wrap SVT-AV1 encoding in helpers.scheduling_kept())"
    )
