"""Test helpers: small real hdf5 datasets for the data and training code, untrained policies for a
real env, and a scripted expert episode."""

from __future__ import annotations

import contextlib
import os

import numpy as np
import torch

from moedp import sim
from moedp.data.hdf5 import write_dataset
from moedp.policy import DiffusionPolicy
from moedp.policy.config import DiffusionConfig, EncoderConfig, MoEConfig, PolicyConfig, UnetConfig
from moedp.training.presets import PROPRIO

OBJECT_DIM = 5


def synthetic_demo(length: int, seed: int, images: bool = False) -> dict:
    """A demo whose step t is recognisable: eef_pos[t, 0] == t (so windows can be checked)."""
    rng = np.random.default_rng(seed)
    t = np.arange(length, dtype=np.float64)
    obs = {
        "robot0_eef_pos": np.stack([t, rng.normal(size=length), rng.normal(size=length)], axis=1),
        "robot0_eef_quat": np.tile([0.0, 0.0, 0.0, 1.0], (length, 1))
        + rng.normal(scale=0.01, size=(length, 4)),
        "robot0_gripper_qpos": rng.uniform(-0.04, 0.04, size=(length, 2)),
        "object": rng.normal(size=(length, OBJECT_DIM)),
    }
    if images:
        obs["agentview_image"] = rng.integers(0, 256, size=(length, 84, 84, 3), dtype=np.uint8)
    actions = np.concatenate(
        [np.tanh(rng.normal(size=(length, 6))), np.sign(rng.normal(size=(length, 1)))], axis=1
    )
    actions[:, 0] = t / 100.0
    return {
        "obs": obs,
        "actions": actions,
        "rewards": np.zeros(length),
        "dones": (t == length - 1).astype(int),
        "states": rng.normal(size=(length, 10)),
        "subtask": (t >= length // 2).astype(int),
    }


def write_synthetic(path, lengths=(30, 25, 40), images: bool = False) -> str:
    demos = [synthetic_demo(n, i, images) for i, n in enumerate(lengths)]
    write_dataset(
        path, demos, env_args={"env_name": "synthetic", "type": 1, "env_kwargs": {}}, subtask_names=["a", "b"]
    )
    return str(path)


def run_expert_episode(task, seed, disturbance=None, probe=None):
    """One expert episode; returns the per-step infos and, if the disturbance fired, the
    object's initial pose and its pose right after the firing step. ``probe(env)``, when
    given, is called after reset and after every step; its values come back as a fourth item."""
    env = sim.make_env(task, disturbance=disturbance)
    try:
        obs, info = env.reset(seed=seed)
        expert = env.make_expert(seed)
        infos = [info]
        probed = [probe(env)] if probe else []
        initial = (env.world.pos(disturbance), env.world.quat(disturbance)) if disturbance else None
        at_fire = []
        while True:
            obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
            infos.append(info)
            if probe:
                probed.append(probe(env))
            if disturbance and info["disturbance"]["step"] == env.step_count:
                at_fire.append((env.world.pos(disturbance), env.world.quat(disturbance)))
            if terminated or truncated:
                break
    finally:
        env.close()
    return (infos, initial, at_fire, probed) if probe else (infos, initial, at_fire)


def write_excerpt(source, out, demo: int = 0, steps: int = 12) -> None:
    """The first `steps` steps of one demo of `source` as a one-demo file: a replay of it renders quickly."""
    from moedp.data.hdf5 import DemoFile

    with DemoFile(source) as f:
        env_args, names, data = f.env_args, f.subtask_names, f.read_demo(demo)
    short = {key: data[key][:steps] for key in ("actions", "rewards", "dones", "states", "subtask")}
    short["obs"] = {key: value[:steps] for key, value in data["obs"].items()}
    write_dataset(out, [short], env_args, names)


class RecordPredictions:
    """Records the observation windows that reach policy.predict_action and the actions it
    returns (the real method runs): `with RecordPredictions(policy) as rec: ...; rec.windows`."""

    def __init__(self, policy):
        self.policy, self.windows, self.actions, self.sequences = policy, [], [], []

    def __enter__(self):
        real = self.policy.predict_action

        def predict_action(obs, **kwargs):
            self.windows.append({k: v.detach().cpu().clone() for k, v in obs.items()})
            out = real(obs, **kwargs)
            self.actions.append(out.action.detach().cpu().clone())
            self.sequences.append(out.action_pred.detach().cpu().clone())  # (B, H, Da): all it predicted
            return out

        self.policy.predict_action = predict_action
        return self

    def __exit__(self, *exc):
        del self.policy.predict_action


def untrained_policy(task: str, num_experts: int | None = 8, inference_steps: int = 10) -> DiffusionPolicy:
    """A tiny low-dim policy (down_dims (16, 32), top-2 of `num_experts`; None: plain DP) that has
    seen no data, normalised from the env's workspace ranges: benchmarks and tests run it in the
    real env. Fixed seed, so every caller gets the same network."""
    env = sim.make_env(task)
    ranges = env.workspace_ranges()
    env.close()
    config = PolicyConfig(
        encoder=EncoderConfig(cameras=(), lowdim={**PROPRIO, "object": len(ranges["object"]["min"])}),
        moe=MoEConfig(num_experts=num_experts, top_k=2) if num_experts else None,
        unet=UnetConfig(down_dims=(16, 32), step_embed_dim=16),
        diffusion=DiffusionConfig(sampler="ddim", num_inference_steps=inference_steps),
    )
    torch.manual_seed(0)
    policy = DiffusionPolicy(config)
    policy.fit_normalizer(ranges)
    return policy.eval()


@contextlib.contextmanager
def scheduling_kept():
    """Put every thread of this process back on the scheduling policy it had. SVT-AV1's encoder
    (PyAV's libsvtav1) switches the process to SCHED_FIFO priority 99 where it may, e.g. as root:
    the rest of the suite and every process it starts would then run real-time, and a spinning
    child never lets its parent run again on that core (the busy loops of test_threads)."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        for tid in map(int, os.listdir("/proc/self/task")):
            with contextlib.suppress(OSError):  # a thread that has just ended
                if os.sched_getscheduler(tid) != policy:
                    os.sched_setscheduler(tid, policy, param)


def exit_status(argv: list[str], capsys) -> tuple[int, str]:
    """(exit status, what went to stderr) of `moedp argv` run in this process (moedp.cli.main
    returns 0 on success and raises SystemExit with the status after saying why)."""
    from moedp.cli import main

    capsys.readouterr()
    try:
        status = main(argv)
    except SystemExit as exited:
        status = exited.code
    return status, capsys.readouterr().err
