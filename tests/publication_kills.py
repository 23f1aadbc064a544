"""SIGKILL a training run at every rename / delete of its checkpoint publication, then its resume
at every one of its own, then resume again to the end; each pair's final step and weights must
equal an uninterrupted run's, and each resume must start from the newest checkpoint whose
completion marker was written before the kill.

    python tests/publication_kills.py DATASET WORK_DIR     (prints one JSON line)

Run by tests/test_faults_train.py in a fresh process: torch is imported once here and every
run is a forked child (a real process that SIGKILLs itself at the chosen operation, through the
hook of moedp.atomic's file-operation layer), so the ~120 runs take about a minute.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

EXTRA = [
    "log.checkpoint_every_steps=2",
    "log.checkpoint_min_seconds=0",
    "optim.max_steps=8",
    "log.tensorboard=false",
]
FIRST_RUN_STEPS = 4  # checkpoints at steps 2 and 4: the first kill lands in the first or second publication
SECOND_RUN_STEPS = 6  # the recovery on resume and the checkpoint at step 6: where the second kill lands
MARKER = "train_state.json"


def publication_op(path: Path, checkpoints: Path) -> bool:
    """A rename / delete of a checkpoint folder, or its completion marker's write or delete."""
    return path.parent == checkpoints or (path.name == MARKER and path.parent.parent == checkpoints)


def main(dataset: str, work: Path) -> dict:
    import torch

    from moedp import atomic
    from moedp.policy.checkpoint import load_tensors
    from moedp.training.checkpoint import find_checkpoint
    from moedp.training.config import TrainConfig
    from moedp.training.trainer import Trainer

    from test_train import tiny_config

    def child(run: Path, resume: bool, kill_at: int | None, until: int | None) -> tuple[str, list[dict]]:
        """Train in a forked process; -> ("killed" | "done" | "failed", its progress records)."""
        progress = run.parent / f"{run.name}.progress.jsonl"
        progress.unlink(missing_ok=True)
        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                log = os.open(run.parent / f"{run.name}.log", os.O_WRONLY | os.O_CREAT | os.O_APPEND)
                os.dup2(log, 1)
                os.dup2(log, 2)
                torch.set_num_threads(1)
                # fsync guards against power loss, not kills (the page cache survives a SIGKILL): off here,
                # it halves the time of the ~120 runs
                os.fsync = lambda fd: None
                checkpoints = run / "checkpoints"
                records = open(progress, "a", buffering=1)
                count, pending = 0, []

                def hook(operation: str, path: Path) -> None:
                    nonlocal count
                    while pending:  # the marker written at the last counted op is complete now
                        written = json.loads(pending.pop().read_text())["step"]
                        records.write(json.dumps({"written": written}) + "\n")
                    if not publication_op(path, checkpoints):
                        return
                    count += 1
                    if count == kill_at:
                        killed = {"killed": count, "op": operation, "path": path.name}
                        records.write(json.dumps(killed) + "\n")
                        records.flush()
                        os.kill(os.getpid(), signal.SIGKILL)
                    if operation == "write":
                        pending.append(path)

                atomic.before_file_op = hook
                config = (
                    TrainConfig.from_dict(json.loads((run / "config.json").read_text()))
                    if resume
                    else tiny_config(dataset, EXTRA)
                )
                trainer = Trainer(config, run, resume=resume)
                records.write(json.dumps({"start": trainer.step}) + "\n")
                trainer.fit(until_step=until)
                code = 0
            except BaseException:
                traceback.print_exc()
            finally:
                os._exit(code)
        _, status = os.waitpid(pid, 0)
        lines = progress.read_text().splitlines() if progress.exists() else []
        records = [json.loads(line) for line in lines]
        if os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL:
            return "killed", records
        return ("done" if os.WEXITSTATUS(status) == 0 else "failed"), records

    def last_written(*record_lists: list[dict]) -> int:
        steps = [r["written"] for records in record_lists for r in records if "written" in r]
        return steps[-1] if steps else 0

    def weights(run: Path) -> dict[str, torch.Tensor]:
        latest = run / "checkpoints" / "latest"
        model, _ = load_tensors(latest / "model.safetensors")
        ema, _ = load_tensors(latest / "policy" / "model.safetensors")
        return {**{f"model.{k}": v for k, v in model.items()}, **{f"ema.{k}": v for k, v in ema.items()}}

    def on_disk(run: Path) -> int:
        found = find_checkpoint(run / "checkpoints")
        return json.loads((found / MARKER).read_text())["step"] if found else 0

    started = time.perf_counter()
    work.mkdir(parents=True, exist_ok=True)
    reference = work / "reference"
    outcome, _ = child(reference, resume=False, kill_at=None, until=None)
    assert outcome == "done", (reference.parent / "reference.log").read_text()[-3000:]
    expected, final_step = weights(reference), on_disk(reference)
    failures, pairs, runs = [], 0, 1

    def fail(where: str, what: str, run: Path) -> None:
        log = run.parent / f"{run.name}.log"
        tail = log.read_text()[-1500:] if log.exists() else ""
        failures.append({"case": where, "problem": what, "log": tail})

    for i in range(1, 100):
        first = work / f"kill{i}"
        outcome, records1 = child(first, resume=False, kill_at=i, until=FIRST_RUN_STEPS)
        runs += 1
        if outcome == "done":
            break  # the first run ends before its i-th publication operation
        if outcome != "killed":
            fail(f"kill {i}", "the first run failed", first)
            continue
        kill1 = records1[-1]
        if on_disk(first) != last_written(records1):
            fail(
                f"kill {i}",
                f"after the kill the newest complete checkpoint is step {on_disk(first)}, "
                f"expected {last_written(records1)}",
                first,
            )
        for j in range(1, 100):
            run = work / f"kill{i}_{j}"
            shutil.copytree(first, run)
            outcome, records2 = child(run, resume=True, kill_at=j, until=SECOND_RUN_STEPS)
            runs += 1
            case = f"kill {i} ({kill1['op']} {kill1['path']}), kill {j}"
            starts = [r["start"] for r in records2 if "start" in r]
            if outcome == "failed":
                fail(case, "the first resume failed", run)
                break
            if starts and starts[0] != last_written(records1):
                fail(
                    case,
                    f"the first resume started at step {starts[0]}, expected {last_written(records1)}",
                    run,
                )
            expected_start = last_written(records1, records2)
            outcome, records3 = child(run, resume=True, kill_at=None, until=None)
            runs += 1
            starts = [r["start"] for r in records3 if "start" in r]
            if outcome != "done":
                fail(case, "the second resume failed", run)
            else:
                pairs += 1
                if starts[0] != expected_start:
                    fail(
                        case, f"the second resume started at step {starts[0]}, expected {expected_start}", run
                    )
                if on_disk(run) != final_step:
                    fail(case, f"final step {on_disk(run)}, expected {final_step}", run)
                else:
                    got = weights(run)
                    differ = [k for k in expected if k not in got or not torch.equal(got[k], expected[k])]
                    if differ:
                        fail(
                            case,
                            f"{len(differ)} tensor(s) differ from the uninterrupted run's: {differ[:3]}",
                            run,
                        )
            shutil.rmtree(run)
            if not any("killed" in r for r in records2):
                break  # the first resume did all its operations before the j-th: every j is done
    return {
        "pairs": pairs,
        "runs": runs,
        "first_run_kill_points": i - 1,
        "final_step": final_step,
        "seconds": round(time.perf_counter() - started, 1),
        "failures": failures,
    }


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], Path(sys.argv[2]))))
