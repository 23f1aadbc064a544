"""Simulation workers for `moedp.evaluation.loop`: each spawned process owns envs, driven over a pipe.

The policy stays in the evaluating process. For every policy call it sends each worker a chunk
of actions; the worker steps its env, checks the physics after every step, adds video frames
when asked, and answers with the last observations and the env's info. A worker that dies
(segfault, SIGKILL, out of memory) or stops answering is replaced by a fresh one, and its
episode is reported as failed with the reason; the other workers are not disturbed.

Processes are started with the spawn method: a forked MuJoCo/EGL context is unsafe. This module
imports neither torch nor robosuite at the top, so spawning a worker stays cheap.
"""

from __future__ import annotations

import multiprocessing
import signal
import traceback
from dataclasses import dataclass
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

import numpy as np

from moedp.errors import MoedpError

# MuJoCo counts these warnings when the physics blows up; it then silently resets the state,
# so the observations stay finite and only the counters tell.
INSTABILITY_WARNINGS = ("mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADQACC", "mjWARN_BADCTRL")
REPLY_TIMEOUT_S = 600.0  # a worker silent this long is killed (a stuck simulation)


@dataclass
class EnvSpec:
    """What every worker builds: the task's envs, reporting only the keys the policy reads."""

    task: str
    observations: str  # "lowdim" | "image"
    obs_keys: tuple[str, ...]
    image_size: int = 84
    history: int = 2  # observations returned per reply (the policy's n_obs_steps)
    video_camera: str = "agentview"
    video_size: int = 256
    video_reflections: bool = False  # the table's mirror pass: cosmetic, and ~45 % of a frame's time
    frame_camera: str | None = None  # render this camera after each reply, for a controller to look at
    frame_size: int = 256
    task_failure: bool = True  # False: the task's own failure (e.g. a wrong order) does not end episodes


@dataclass
class EpisodeStart:
    disturbance: str | None  # the disturbed object, None for nominal
    seed: int
    max_steps: int
    video_path: str | None = None


@dataclass
class Reply:
    """A worker's answer to a reset or a chunk of actions."""

    # a chunk's last `history` observations, oldest first (fewer when the episode ended before
    # them: the steps before those are not observed, so an image env does not render them)
    obs: list[dict[str, np.ndarray]]
    info: dict | None  # the env's info after the last good step; None only when the worker crashed
    # or the reset failed
    steps: int  # env steps since the reset
    done: bool = False
    success: bool = False
    # why a finished episode did not succeed: "timeout", "task failed", "non-finite action",
    # "simulation unstable: ...", "reset failed: ...", "worker crashed: ..."; None otherwise
    failure: str | None = None
    video_path: str | None = None  # the finished video (written when the episode ended)
    frame: np.ndarray | None = None  # spec.frame_camera's view of the latest state (None when not asked)
    subtask_done_steps: list[int | None] | None = None  # first env step each subtask was done (None: not yet)


class EpisodeRunner:
    """The worker side, usable in-process too: envs per disturbance, one episode at a time."""

    def __init__(self, spec: EnvSpec):
        self.spec = spec
        self.envs: dict[str | None, Any] = {}  # disturbance -> env, built on first use
        self.env = None
        self.video = None
        self.start: EpisodeStart | None = None

    def describe(self, _=None) -> dict:
        """The nominal env's observation shapes and the task's subtasks (checked by the caller)."""
        env = self._env(None)
        return {
            "obs_shapes": {k: tuple(space.shape) for k, space in env.observation_space.spaces.items()},
            "subtask_names": list(env.task.subtask_names),
            "horizon": env.task.horizon,
        }

    def reset(self, start: EpisodeStart) -> Reply:
        self._close_video(keep=False)
        self.start = start
        try:
            self.env = self._env(start.disturbance)
            obs, info = self.env.reset(seed=start.seed)
        except Exception as err:  # a placement that cannot be solved, a broken model
            self.envs.pop(start.disturbance, None)
            return Reply([], None, 0, done=True, failure=f"reset failed: {_describe(err)}")
        self._warnings = self._instability_counts()
        self._done_steps = [0 if done else None for done in info["subtasks_done"]]
        self._info = info
        if start.video_path is not None:
            from moedp.video import VideoWriter

            self.video = VideoWriter(start.video_path, fps=20)
            self.video.add(self._video_frame())
        return Reply(
            [self._keep(obs)], info, 0, frame=self._frame(), subtask_done_steps=list(self._done_steps)
        )

    def step(self, actions: np.ndarray) -> Reply:
        env, start = self.env, self.start
        history: list[dict] = []
        info, success, failure, done = self._info, False, None, False  # info: of the last good step
        actions = np.asarray(actions, dtype=np.float64)
        # the reply keeps the chunk's last `history` observations: only those need camera frames
        kept_from = len(actions) - self.spec.history
        for i, action in enumerate(actions):
            if not np.isfinite(action).all():
                failure, done = "non-finite action", True
                break
            try:
                obs, _, terminated, truncated, info = env.step(action, images=i >= kept_from)
            except Exception as err:
                failure, done = f"simulation unstable: {_describe(err)}", True
                self.envs.pop(start.disturbance, None)  # rebuild it rather than trust its state
                break
            unstable = self._instability_message(obs)
            if unstable:
                failure, done = f"simulation unstable: {unstable}", True
                break
            if i >= kept_from:
                history.append(self._keep(obs))
            for j, subtask_done in enumerate(info["subtasks_done"]):
                if subtask_done and self._done_steps[j] is None:
                    self._done_steps[j] = env.step_count
            self._info = info
            if self.video is not None:
                self.video.add(self._video_frame())
            success = bool(info["success"])
            if success or terminated or truncated or env.step_count >= start.max_steps:
                done = True
                failure = None if success else ("task failed" if terminated else "timeout")
                break
        reply = Reply(
            history,  # only the kept steps were appended
            info,
            env.step_count,
            done,
            success,
            failure,
            frame=None if done else self._frame(),
            subtask_done_steps=list(self._done_steps),
        )
        if done:
            reply.video_path = self._close_video(keep=True)
        return reply

    def close(self) -> None:
        self._close_video(keep=False)
        for env in self.envs.values():
            env.close()
        self.envs.clear()

    # --- internals ---------------------------------------------------------------
    def _env(self, disturbance: str | None):
        if disturbance not in self.envs:
            from moedp import sim

            self.envs[disturbance] = sim.make_env(
                self.spec.task,
                observations=self.spec.observations,
                disturbance=disturbance,
                seed=0,
                image_size=self.spec.image_size,
                task_failure=self.spec.task_failure,
            )
        return self.envs[disturbance]

    def _frame(self) -> np.ndarray | None:
        if self.spec.frame_camera is None:
            return None
        return self.env.render(camera=self.spec.frame_camera, size=self.spec.frame_size)

    def _keep(self, obs: dict) -> dict[str, np.ndarray]:
        # copy: the env may hand out views of buffers it overwrites on the next step
        return {key: np.array(obs[key]) for key in self.spec.obs_keys}

    def _instability_counts(self) -> np.ndarray:
        import mujoco

        data = self.env.world.data
        return np.array([data.warning[getattr(mujoco.mjtWarning, w)].number for w in INSTABILITY_WARNINGS])

    def _instability_message(self, obs: dict) -> str | None:
        counts = self._instability_counts()
        fired = [w for w, before, now in zip(INSTABILITY_WARNINGS, self._warnings, counts) if now > before]
        self._warnings = counts
        if fired:
            return "MuJoCo warning " + ", ".join(fired)
        bad = [
            k
            for k, v in obs.items()
            if np.issubdtype(np.asarray(v).dtype, np.floating) and not np.isfinite(v).all()
        ]
        return f"non-finite observation {', '.join(bad)}" if bad else None

    def _video_frame(self) -> np.ndarray:
        return self.env.render(
            camera=self.spec.video_camera, size=self.spec.video_size, reflections=self.spec.video_reflections
        )

    def _close_video(self, keep: bool) -> str | None:
        if self.video is None:
            return None
        video, self.video = self.video, None
        if not keep:
            video.abort()
            return None
        video.close()
        return str(video.path)


def _describe(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}"


def _worker_main(conn, spec: EnvSpec) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C belongs to the parent, which closes the pool
    runner = EpisodeRunner(spec)
    try:
        while True:
            command, payload = conn.recv()
            if command == "close":
                break
            try:
                conn.send(("ok", getattr(runner, command)(payload)))
            except Exception:  # a bug, not an episode failure: the parent raises it
                conn.send(("error", traceback.format_exc()))
    except (EOFError, KeyboardInterrupt):
        pass  # the parent is gone
    finally:
        runner.close()


class WorkerError(MoedpError, RuntimeError):
    """A worker raised outside an episode (a bug or a bad env spec); carries its traceback."""


class WorkerPool:
    """`size` worker processes, one env slot each, addressed by slot index 0..size-1.

    Use as a context manager; it can serve several evaluations of the same `EnvSpec`.
    """

    def __init__(self, spec: EnvSpec, size: int, reply_timeout: float = REPLY_TIMEOUT_S):
        if size < 1:
            raise ValueError(f"workers must be >= 1, got {size}")
        self.spec, self.size, self.reply_timeout = spec, size, reply_timeout
        self._context = multiprocessing.get_context("spawn")
        self._procs: list = [None] * size
        self._conns: list = [None] * size
        self.restarts = 0

    def __enter__(self) -> WorkerPool:
        for slot in range(self.size):
            self._start(slot)
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._procs]

    def describe(self) -> dict:
        """Build the nominal env in worker 0 and report its observation shapes; raises on error."""
        reply = self.request({0: ("describe", None)})[0]
        if isinstance(reply, Reply):  # the worker died building the env
            raise WorkerError(f"worker died while building the {self.spec.task} env: {reply.failure}")
        return reply

    def request(self, messages: dict[int, tuple[str, Any]]) -> dict[int, Any]:
        """Send each slot its (command, payload) and wait for every answer.

        A worker that dies or stays silent for `reply_timeout` seconds answers with a failed,
        finished `Reply` and is replaced. A worker that raises makes this raise WorkerError.
        """
        answers: dict[int, Any] = {}
        for slot, message in messages.items():
            try:
                self._conns[slot].send(message)
            except (BrokenPipeError, ConnectionError, EOFError, OSError):
                answers[slot] = self._crashed(slot)
        waiting = [slot for slot in messages if slot not in answers]
        while waiting:
            ready = wait(
                [self._conns[s] for s in waiting] + [self._procs[s].sentinel for s in waiting],
                timeout=self.reply_timeout,
            )
            if not ready:
                for slot in waiting:
                    answers[slot] = self._crashed(slot, f"no answer for {self.reply_timeout:.0f} s")
                break
            for slot in list(waiting):
                conn = self._conns[slot]
                if conn not in ready and self._procs[slot].sentinel not in ready:
                    continue
                try:
                    if not conn.poll():  # the process ended without answering
                        raise EOFError
                    status, value = conn.recv()
                except (EOFError, ConnectionError, OSError):
                    answers[slot] = self._crashed(slot)
                else:
                    if status == "error":
                        raise WorkerError(f"worker {slot} raised:\n{value}")
                    answers[slot] = value
                waiting.remove(slot)
        return answers

    def close(self) -> None:
        for slot in range(self.size):
            proc, conn = self._procs[slot], self._conns[slot]
            if proc is None:
                continue
            try:
                conn.send(("close", None))
            except (BrokenPipeError, ConnectionError, OSError):
                pass
            proc.join(timeout=10)
            if proc.is_alive():
                proc.kill()
                proc.join()
            conn.close()
            self._procs[slot] = self._conns[slot] = None

    # --- internals ---------------------------------------------------------------
    def _start(self, slot: int) -> None:
        parent, child = self._context.Pipe()
        proc = self._context.Process(
            target=_worker_main, args=(child, self.spec), daemon=True, name=f"moedp-eval-worker-{slot}"
        )
        proc.start()
        child.close()  # only the worker holds its end, so its death shows up as EOF here
        self._procs[slot], self._conns[slot] = proc, parent

    def _crashed(self, slot: int, why: str | None = None) -> Reply:
        proc = self._procs[slot]
        if why is None:
            proc.join(timeout=5)  # its pipe closed: it is exiting
        if proc.is_alive():
            proc.kill()
            proc.join()
            why = why or "stopped answering"
        why = why or _exit_description(proc.exitcode)
        self._conns[slot].close()
        self._start(slot)
        self.restarts += 1
        return Reply([], None, 0, done=True, failure=f"worker crashed: {why}")


def _exit_description(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def video_tmp_path(path: str | Path) -> Path:
    """Where `moedp.video.VideoWriter` writes `path` until it is complete (left behind by a crash)."""
    path = Path(path)
    return path.with_name(path.name + ".tmp")
