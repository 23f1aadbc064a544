"""`moedp replay`: check a dataset by replaying its stored states, like robomimic's
playback_dataset.py with states.

    moedp replay data/hammer_cleanup.hdf5 --demo 0 --video demo0.mp4 [--overwrite] [--camera agentview]
        [--size 256]

The env is rebuilt from the file's env_args; every stored state is set in turn and the
observation recomputed from it. The largest difference from the stored observation, per
key, says whether obs, states and env agree (they should, to float round-off). With
--video, each state is also rendered into an mp4 (written atomically; an existing one is
replaced only with --overwrite).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from moedp import sim
from moedp.atomic import refuse_existing
from moedp.data.hdf5 import DatasetError, DemoFile
from moedp.video import VideoWriter


def is_image_key(key: str) -> bool:
    return key.endswith("_image")


def replay(
    path: str | Path,
    demo: str | int = 0,
    video: str | Path | None = None,
    camera: str = "agentview",
    size: int = 256,
    overwrite: bool = False,
) -> dict[str, float]:
    """Set each stored state of ``demo``; returns the max abs deviation per obs key (for
    images, the mean abs pixel difference of the worst frame). Renders ``camera`` into
    ``video`` when given; an existing ``video`` is replaced only with ``overwrite``."""
    if size < 16:
        raise ValueError(f"--size {size}: expected at least 16 pixels")
    if video is not None:
        refuse_existing(Path(video), overwrite, ValueError)
    with DemoFile(path) as f:
        env_kwargs = f.env_args.get("env_kwargs")
        data = f.read_demo(demo)
    if not isinstance(env_kwargs, dict) or "task" not in env_kwargs:
        raise DatasetError(
            f"{path}: data.attrs['env_args'] lacks 'env_kwargs' with a 'task'; "
            "expected a file written by `moedp collect`"
        )
    if "states" not in data:
        raise DatasetError(
            f"{path}: missing key 'data/{_demo_name(demo)}/states'; replay needs the stored states"
        )

    env = sim.make_env(**env_kwargs)
    try:
        env.reset(seed=0)
        deviation = {key: 0.0 for key in data["obs"]}
        with _maybe_video(VideoWriter, video, fps=env.metadata["render_fps"]) as writer:
            for t, state in enumerate(data["states"]):
                env.set_state(state)
                obs = env.observe()
                for key, stored in data["obs"].items():
                    if key not in obs:
                        raise DatasetError(
                            f"{path}: obs key '{key}' is not produced by the rebuilt env "
                            f"(it produces {sorted(obs)})"
                        )
                    diff = np.abs(np.asarray(obs[key], dtype=np.float64) - stored[t])
                    # images: a one-pixel shift of an edge is a 255 max, so judge by the frame's mean
                    frame_deviation = diff.mean() if is_image_key(key) else diff.max(initial=0.0)
                    deviation[key] = max(deviation[key], float(frame_deviation))
                if writer is not None:
                    writer.add(_render(env, camera, size))
    finally:
        env.close()
    return deviation


def _render(env, camera: str, size: int) -> np.ndarray:
    try:
        return env.render(camera=camera, size=size)
    except ValueError as err:  # mujoco: 'The camera "x" does not exist.'
        raise ValueError(f"--camera {camera!r}: {err}") from None


def _demo_name(demo: str | int) -> str:
    return f"demo_{demo}" if isinstance(demo, int) else demo


class _maybe_video:
    """VideoWriter when a path is given, else a no-op context yielding None."""

    def __init__(self, writer_cls, path, fps):
        self.writer = writer_cls(path, fps=fps) if path is not None else None

    def __enter__(self):
        return self.writer

    def __exit__(self, *exc):
        if self.writer is not None:
            self.writer.__exit__(*exc)
