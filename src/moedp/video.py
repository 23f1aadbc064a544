"""Atomic mp4 writing: frames go to ``<out>.tmp`` and the file appears only when complete."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


class VideoWriter:
    """H.264 mp4 writer (imageio-ffmpeg). Use as a context manager::

    with VideoWriter("out.mp4", fps=20) as video:
        video.add(frame)   # uint8 (H, W, 3), every frame the same size
    """

    def __init__(self, path: str | os.PathLike, fps: float = 20):
        self.path = Path(path)
        self.tmp_path = self.path.with_name(self.path.name + ".tmp")
        self.fps = fps
        self._writer = None
        self.frames = 0

    def add(self, frame: np.ndarray) -> None:
        frame = np.ascontiguousarray(frame, dtype=np.uint8)
        if self._writer is None:
            import imageio_ffmpeg

            self.path.parent.mkdir(parents=True, exist_ok=True)
            height, width = frame.shape[:2]
            # "-f mp4": ffmpeg cannot infer the container from the .tmp name
            self._writer = imageio_ffmpeg.write_frames(
                str(self.tmp_path),
                (width, height),
                fps=self.fps,
                codec="libx264",
                pix_fmt_out="yuv420p",
                macro_block_size=2,
                output_params=["-f", "mp4"],
            )
            self._writer.send(None)  # start the generator
        self._writer.send(frame)
        self.frames += 1

    def close(self) -> None:
        if self._writer is None:
            raise ValueError(f"{self.path}: no frames were added; refusing to write an empty video")
        try:
            self._writer.close()  # ffmpeg finishes the file here
            self._writer = None
            os.replace(self.tmp_path, self.path)
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        self.tmp_path.unlink(missing_ok=True)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
