"""`moedp collect`: run a task's scripted expert and save the successful episodes as a
robomimic-layout hdf5 file (see moedp.data.hdf5 and docs/data.md).

    moedp collect --task hammer_cleanup --episodes 100 --out data/hammer_cleanup.hdf5 \\
        [--observations lowdim|image] [--workers 2] [--seed 0] [--max-attempts N] [--overwrite]

Step convention: step t records the observation, flat MuJoCo state and subtask index
(``info["subtask_index"]``, the first unfinished subtask) as they were *before* action t,
then action t and the reward it earned; ``dones`` is 1 on the last step. An episode ends
as soon as the task succeeds, so the last step's label is the last subtask, and the term
signal of subtask k turns 1 at the first step whose label exceeds k.

Determinism: attempt i runs with a seed derived from (--seed, i) only, and episodes are
kept in attempt order (the first --episodes successes), never in the order workers finish
them. The same --seed therefore gives the same file for any --workers.

Demonstrations are nominal: the disturbance is always off while collecting.
"""

from __future__ import annotations

import multiprocessing
import signal
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np

from moedp import sim
from moedp.atomic import refuse_existing, unwritable_reason
from moedp.data.hdf5 import START_KEYS, DatasetWriter
from moedp.errors import MoedpError
from moedp.progress import progress_bar
from moedp.sim.primitives import OPEN

# Robomimic's EnvType.ROBOSUITE_TYPE: the sim is robosuite, though env_name is a moedp task.
ROBOMIMIC_ROBOSUITE_TYPE = 1
OBSERVATION_MODES = ("lowdim", "image")


class CollectError(MoedpError, RuntimeError):
    """Bad option, or too few successful episodes; nothing was written."""


@dataclass
class CollectStats:
    attempts: int
    successes: int
    steps: int
    seconds: float
    demos: int  # = successes unless --skill-starts splits episodes

    @property
    def success_rate(self) -> float:
        return self.successes / max(self.attempts, 1)

    @property
    def episodes_per_minute(self) -> float:
        return 60.0 * self.successes / max(self.seconds, 1e-9)


START_AROUND = ("home", "objects")


@dataclass(frozen=True)
class RandomStarts:
    """Where recording starts (`--start-spread`, `--skill-starts`, `--start-around`; `run_episode`).
    The default records every demo from home, as the scripted expert starts."""

    spread: float = 0.0  # m: how far from its centre a random start may be; 0: none
    skill_prob: float = 0.0  # per skill, the chance of a random start before it; 0: only the demo's start
    around: str = "home"  # centres: home, or home and (at home's height) above every object and fixture

    def check(self) -> None:
        if not 0.0 <= self.spread <= 0.5:
            raise CollectError(f"--start-spread must be between 0 and 0.5 m, got {self.spread}")
        if not 0.0 <= self.skill_prob <= 1.0:
            raise CollectError(f"--skill-starts must be a probability between 0 and 1, got {self.skill_prob}")
        if self.around not in START_AROUND:
            raise CollectError(f"--start-around {self.around!r}: expected one of {START_AROUND}")
        if (self.skill_prob or self.around != "home") and not self.spread:
            raise CollectError(
                "--skill-starts and --start-around need --start-spread M "
                "(how far from its centre a random start may be)"
            )

    def env_args(self) -> dict[str, Any]:
        """What the dataset's env_args record (nothing for the default)."""
        values = (self.spread, self.skill_prob, self.around if self.spread else "home")
        return {key: value for key, value in zip(START_KEYS, values) if value and value != "home"}


def episode_seed(base_seed: int, attempt: int) -> int:
    """Seed of attempt ``attempt``: depends on nothing else, so workers cannot change it."""
    return int(np.random.SeedSequence([base_seed, attempt]).generate_state(1)[0])


def collect(
    task: str,
    episodes: int,
    out: str | Path,
    observations: str = "lowdim",
    workers: int = 2,
    seed: int = 0,
    max_attempts: int | None = None,
    progress: bool = True,
    overwrite: bool = False,
    starts: RandomStarts = RandomStarts(),
) -> CollectStats:
    """Collect ``episodes`` successful expert episodes of ``task`` into ``out``; an existing ``out``
    is replaced only with ``overwrite`` (checked before anything runs). ``starts``: where the
    recording starts (`run_episode`); with random skill starts an episode is stored as one demo
    per recorded stretch."""
    out = Path(out)
    if out.is_dir():
        raise CollectError(f"--out {out} is a directory; give the .hdf5 file to write")
    refuse_existing(out, overwrite, CollectError)
    if (reason := unwritable_reason(out)) is not None:  # before any episode, not after all of them
        raise CollectError(f"--out {out}: cannot be written: {reason}")

    if episodes < 1:
        raise CollectError(f"--episodes must be >= 1, got {episodes}")
    if observations not in OBSERVATION_MODES:
        raise CollectError(f"--observations {observations!r}: expected one of {OBSERVATION_MODES}")
    if workers < 1:
        raise CollectError(f"--workers must be >= 1, got {workers}")
    starts.check()
    max_attempts = 2 * episodes + 10 if max_attempts is None else max_attempts
    if max_attempts < episodes:
        raise CollectError(f"--max-attempts ({max_attempts}) must be >= --episodes ({episodes})")
    try:
        task_spec = sim.get_task(task)
    except ValueError as err:
        raise CollectError(f"--task: {err}") from None

    start = time.monotonic()
    attempts = successes = steps = demos = 0
    with _EpisodeRunner(task, observations, workers) as runner:
        env_args = _dataset_env_args(runner.env_args())
        env_args |= starts.env_args()
        seeds = [episode_seed(seed, i) for i in range(max_attempts)]
        with (
            DatasetWriter(out, env_args, task_spec.subtask_names) as writer,
            progress_bar(total=episodes, unit="episode", desc=f"collect {task}", disable=not progress) as bar,
        ):
            for stretches in runner.episodes(seeds, starts):  # in attempt order
                attempts += 1
                if stretches is not None:
                    for i, stretch in enumerate(stretches):
                        writer.add_demo(stretch, continued=i < len(stretches) - 1)
                        demos += 1
                        steps += len(stretch["actions"])
                    successes += 1
                bar.set_postfix(attempts=attempts, success=f"{successes / attempts:.0%}", refresh=False)
                bar.update(stretches is not None)
                if successes == episodes:
                    break
            if successes < episodes:
                raise CollectError(
                    f"only {successes} of {attempts} attempts of {task} succeeded, "
                    f"{episodes} needed; raise --max-attempts (nothing written to {out})"
                )
    return CollectStats(attempts, successes, steps, time.monotonic() - start, demos)


def _dataset_env_args(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """Robomimic's env_args (env_name, type, env_kwargs) plus moedp's task fields.
    ``env_kwargs`` is ``env.env_args``: ``sim.make_env(**env_kwargs)`` rebuilds the env."""
    return {
        "env_name": env_kwargs["task"],
        "type": ROBOMIMIC_ROBOSUITE_TYPE,
        "env_kwargs": env_kwargs,
        "task": env_kwargs["task"],
        "observations": env_kwargs["observations"],
        "disturbance": env_kwargs["disturbance"],
    }


class _EpisodeRunner:
    """Runs expert episodes in this process (1 worker) or in a pool of spawned processes."""

    def __init__(self, task: str, observations: str, workers: int):
        self.env_spec = (task, observations)
        self.workers = workers
        self.pool = None

    def __enter__(self) -> _EpisodeRunner:
        if self.workers > 1:
            # spawn, not fork: a forked MuJoCo/EGL context in the children is unsafe.
            context = multiprocessing.get_context("spawn")
            self.pool = context.Pool(self.workers, initializer=_ignore_sigint)
        return self

    def env_args(self) -> dict[str, Any]:
        if self.pool is None:
            return _worker_env_args(self.env_spec)
        return self.pool.apply(_worker_env_args, (self.env_spec,))

    def episodes(self, seeds: list[int], starts: RandomStarts) -> Iterator[list[dict[str, Any]] | None]:
        """Each seed's episode as its recorded stretches (None when it failed), in the order of ``seeds``."""
        jobs = [(self.env_spec, seed, starts) for seed in seeds]
        if self.pool is None:
            return map(_run_attempt, jobs)
        return self._in_flight(iter(jobs))

    def _in_flight(self, jobs: Iterator[tuple]) -> Iterator[dict[str, Any] | None]:
        """Results in submission order with at most `workers` attempts submitted and unread, so
        that a caller who stops early leaves only those few running (waited for in __exit__)."""
        pending = deque(self.pool.apply_async(_run_attempt, (job,)) for job in islice(jobs, self.workers))
        while pending:
            result = pending.popleft().get()
            job = next(jobs, None)
            if job is not None:
                pending.append(self.pool.apply_async(_run_attempt, (job,)))
            yield result

    def __exit__(self, exc_type, *exc) -> None:
        if self.pool is None:
            _close_worker_env()
        elif exc_type is None:
            # wait for the few attempts still running: Pool.terminate() with tasks still queued
            # can leave its task thread blocked forever on the queue's lock (seen under load)
            self.pool.close()
            self.pool.join()
        else:
            self.pool.terminate()
            self.pool.join()


# One env per process, built on first use and reused across its episodes. Built lazily,
# not in a Pool initializer: an initializer that raises makes the pool respawn forever,
# while an error here reaches the parent through apply/imap.
_worker_env = None
_worker_env_spec: tuple[str, str] | None = None


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it terminates the pool


def _env_for(env_spec: tuple[str, str]):
    global _worker_env, _worker_env_spec
    if _worker_env_spec != env_spec:
        _close_worker_env()
        task, observations = env_spec
        _worker_env = sim.make_env(task, observations=observations, disturbance=None, seed=0)
        _worker_env_spec = env_spec
    return _worker_env


def _close_worker_env() -> None:
    global _worker_env, _worker_env_spec
    if _worker_env is not None:
        _worker_env.close()
    _worker_env, _worker_env_spec = None, None


def _worker_env_args(env_spec: tuple[str, str]) -> dict[str, Any]:
    return _env_for(env_spec).env_args


def _run_attempt(job: tuple[tuple[str, str], int, RandomStarts]) -> list[dict[str, Any]] | None:
    env_spec, seed, starts = job
    return run_episode(_env_for(env_spec), seed, sim.get_task(env_spec[0]).horizon, starts)


START_MAX_STEPS = 100  # steps to reach the random start; a start not reached by then is taken as it is
START_MIN_HEIGHT = 0.12  # m above the table top: the gripper never starts among the objects
RELEASE_STEPS = 8  # steps to open the gripper before leaving a finished skill (a drawer handle may be held)


def _random_target(env, rng: np.random.Generator, home: np.ndarray, starts: RandomStarts) -> np.ndarray:
    """A point drawn uniformly within +-spread (x, y) and -spread .. +spread/4 (z) of a centre, at
    least START_MIN_HEIGHT above the table. The centre is home, or (``around`` "objects") one drawn
    uniformly from home and the points at home's height above every object and fixture as they
    are now: skills end near objects, so a later skill then also starts where another one ended."""
    centre = home
    if starts.around == "objects":
        names = [*env.world.movable_names, *(f.name for f in env.task.fixtures())]
        centres = [home, *(np.array([*env.world.pos(n)[:2], home[2]]) for n in names)]
        centre = centres[int(rng.integers(len(centres)))]
    spread = starts.spread
    target = centre + rng.uniform([-spread, -spread, -spread], [spread, spread, spread / 4])
    target[2] = max(target[2], env.world.table_top + START_MIN_HEIGHT)
    return target


def _random_start(env, expert, target: np.ndarray, lift: bool, obs: dict, info: dict):
    """Move the open gripper to ``target`` without recording it: straight from home, or (``lift``:
    from where a skill ended, among the objects) after opening and rising to the target's height.
    The expert's own random stream (its style, its noise) is untouched."""
    if lift:
        hold = env.world.eef_pos.copy()
        for _ in range(RELEASE_STEPS):
            obs, _, _, _, info = env.step(np.clip(expert.servo_to(hold, None, OPEN), -1.0, 1.0))
    for _ in range(START_MAX_STEPS):
        eef = env.world.eef_pos
        if np.linalg.norm(eef - target) < 0.01:
            break
        rising = lift and eef[2] < target[2] - 0.02
        waypoint = np.array([eef[0], eef[1], target[2]]) if rising else target
        obs, _, _, _, info = env.step(np.clip(expert.servo_to(waypoint, None, OPEN), -1.0, 1.0))
    return obs, info


def run_episode(
    env, seed: int, horizon: int, starts: RandomStarts = RandomStarts()
) -> list[dict[str, Any]] | None:
    """One expert episode of at most ``horizon`` recorded steps: its recorded stretches if it
    succeeded, else None. Each stretch becomes one demo; without random skill starts there is one,
    the whole episode.

    ``starts.spread`` > 0 (m): the recording starts once the open gripper has been moved to a
    random point (`_random_target`). ``starts.skill_prob`` = P > 0: instead, before each of the
    expert's skills (the first included) with probability P, the gripper is moved, unrecorded, to
    such a point, and a new stretch begins there: every subtask is then seen starting from many
    gripper positions, not only from where the previous one ended (docs/control.md). The draws
    come from a stream of their own, seeded by ``seed``."""
    obs, info = env.reset(seed=seed)
    expert = env.make_expert(seed)
    rng = np.random.default_rng([seed, 1])
    home = env.world.eef_pos.copy()
    if starts.spread > 0 and not starts.skill_prob:
        obs, info = _random_start(env, expert, _random_target(env, rng, home, starts), False, obs, info)
    stretches: list[dict[str, Any]] = []
    record: dict[str, list] = {key: [] for key in ("obs", "actions", "rewards", "states", "subtask")}
    skill = None
    for _ in range(horizon):
        pending = expert.pending_skill() if starts.skill_prob else None
        if pending is not skill:
            skill = pending
            if skill is not None and rng.random() < starts.skill_prob:
                if record["actions"]:
                    stretches.append(_stretch(record))
                    record = {key: [] for key in record}
                target = _random_target(env, rng, home, starts)
                obs, info = _random_start(env, expert, target, bool(stretches), obs, info)
                if info["success"]:  # the move itself let go of the last object: no skill left to record
                    return None
        # Copy: the env may hand out views of buffers it overwrites on the next step.
        record["obs"].append({key: np.array(value) for key, value in obs.items()})
        record["states"].append(np.array(env.get_state()))
        record["subtask"].append(int(info["subtask_index"]))
        action = np.asarray(expert.act(obs, info), dtype=np.float64)
        obs, reward, terminated, _, info = env.step(action)
        record["actions"].append(action)
        record["rewards"].append(float(reward))
        if info["success"] or terminated:
            break
    if not info["success"]:
        return None
    return [*stretches, _stretch(record)]


def _stretch(record: dict[str, list]) -> dict[str, Any]:
    """A recorded stretch as the arrays of one demo (``dones`` 1 on its last step)."""
    steps = len(record["actions"])
    return {
        "obs": {key: np.stack([o[key] for o in record["obs"]]) for key in record["obs"][0]},
        "actions": np.stack(record["actions"]),
        "rewards": np.array(record["rewards"]),
        "dones": (np.arange(steps) == steps - 1).astype(np.int64),
        "states": np.stack(record["states"]),
        "subtask": np.array(record["subtask"]),
    }
