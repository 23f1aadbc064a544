"""Rollout videos with the dominant expert and the subtask drawn on every frame (paper Fig. 1/4).

`overlay_videos` re-runs evaluation episodes 0..K-1 of a nominal and a disturbed condition with
the same evaluation seeds (so episode k starts from the same scene in both), lets the eval
workers record the raw agentview frames, and then draws, per frame:

    a border and a header bar in the colour of the expert that carried the frame's action, with
    its index and router probability; a footer with the subtask the simulator reported at that
    policy call and a strip of the whole episode's expert colours with a cursor; a red
    "disturbance" flag from the step the object was put back.

Nominal and disturbed play side by side; the shorter episode holds its last frame. The routing
drawn is that of the re-run itself, so frames and experts always belong together. Frame j shows
the state after j env steps; its action came from the last policy call at or before step j-1.
The subtask label is the one reported at that call (it can lag the scene by up to Ta steps).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from moedp.analysis.evaluations import episode_record
from moedp.analysis.plots import expert_colour, subtask_colour
from moedp.evaluation.loop import conditions_for, evaluate
from moedp.video import VideoWriter

HEADER, FOOTER, BORDER, STRIP = 22, 38, 5, 8
DISTURBANCE_FLAG_STEPS = 40  # how long the red flag stays up after the disturbance


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)  # Pillow >= 10.1: a scalable built-in font
    except TypeError:
        return ImageFont.load_default()


def read_frames(path: str | os.PathLike) -> list[np.ndarray]:
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    width, height = next(reader)["size"]
    return [np.frombuffer(raw, dtype=np.uint8).reshape(height, width, 3) for raw in reader]


def call_of_frame(frame: int, call_steps: np.ndarray) -> int:
    """Index of the policy call whose action produced frame `frame` (frame 0: the first call)."""
    return max(int(np.searchsorted(call_steps, max(frame - 1, 0), side="right")) - 1, 0)


def annotate_episode(
    frames: list[np.ndarray], episode: dict, subtask_names: list[str], title: str
) -> list[np.ndarray]:
    """Draw the overlay on every frame of one episode (its eval record with "routing")."""
    from PIL import Image, ImageDraw

    routing = episode["routing"]
    record = episode_record(routing)
    steps = routing["steps"]
    font, small = _font(14), _font(12)
    height, width = frames[0].shape[:2]
    panel_w, panel_h = width + 2 * BORDER, HEADER + height + 2 * BORDER + FOOTER
    frame_calls = [call_of_frame(j, steps) for j in range(len(frames))]
    strip = np.array([expert_colour(int(record.dominant[c])) for c in frame_calls], dtype=np.uint8)
    strip_x = np.linspace(0, len(frames) - 1, panel_w - 2 * BORDER).round().astype(int)
    strip_row = strip[strip_x]  # (panel width, 3): the episode's expert colours, resampled
    disturbance = episode.get("disturbance_step") if episode.get("disturbance_fired") else None
    out = []
    for j, frame in enumerate(frames):
        c = frame_calls[j]
        expert = int(record.dominant[c])
        colour = expert_colour(expert)
        label = int(routing["subtask"][c])
        subtask = subtask_names[label] if 0 <= label < len(subtask_names) else "done"
        panel = Image.new("RGB", (panel_w, panel_h), (20, 20, 20))
        draw = ImageDraw.Draw(panel)
        draw.rectangle([0, HEADER, panel_w - 1, HEADER + height + 2 * BORDER - 1], fill=colour)
        panel.paste(Image.fromarray(frame), (BORDER, HEADER + BORDER))
        draw.rectangle([0, 0, panel_w - 1, HEADER - 1], fill=colour)
        override = " (override)" if routing["overridden"][c] else ""
        header = f"{title}   expert {expert}  p={routing['probs'][c, expert]:.2f}{override}"
        draw.text((6, 3), header, fill=_ink(colour), font=small)
        top = HEADER + height + 2 * BORDER
        s_colour = tuple(int(255 * v) for v in subtask_colour(label, len(subtask_names)))
        draw.rectangle([BORDER, top + 3, BORDER + 10, top + 15], fill=s_colour)
        draw.text((BORDER + 16, top + 1), f"{subtask}   step {j}", fill=(235, 235, 235), font=font)
        strip_top = top + FOOTER - STRIP - 4
        panel_array = np.asarray(panel).copy()
        panel_array[strip_top : strip_top + STRIP, BORDER : panel_w - BORDER] = strip_row[None]
        cursor = BORDER + int(j / max(len(frames) - 1, 1) * (panel_w - 2 * BORDER - 1))
        panel_array[strip_top - 2 : strip_top + STRIP + 2, max(cursor - 1, 0) : cursor + 1] = 255
        if disturbance is not None and disturbance <= j < disturbance + DISTURBANCE_FLAG_STEPS:
            flag = Image.fromarray(panel_array)
            ImageDraw.Draw(flag).text(
                (BORDER + 6, HEADER + BORDER + 4),
                "disturbance: object put back",
                fill=(255, 40, 40),
                font=font,
            )
            panel_array = np.asarray(flag)
        out.append(panel_array)
    return out


def annotate_plain(frames: list[np.ndarray], episode: dict, title: str) -> list[np.ndarray]:
    """The same panel geometry as `annotate_episode`, for a policy without a router (DP): a grey
    frame, the title and the step; the disturbance flag as there."""
    from PIL import Image, ImageDraw

    font, small = _font(14), _font(12)
    height, width = frames[0].shape[:2]
    panel_w, panel_h = width + 2 * BORDER, HEADER + height + 2 * BORDER + FOOTER
    disturbance = episode.get("disturbance_step") if episode.get("disturbance_fired") else None
    out = []
    for j, frame in enumerate(frames):
        panel = Image.new("RGB", (panel_w, panel_h), (20, 20, 20))
        draw = ImageDraw.Draw(panel)
        draw.rectangle([0, 0, panel_w - 1, HEADER + height + 2 * BORDER - 1], fill=(110, 110, 110))
        panel.paste(Image.fromarray(frame), (BORDER, HEADER + BORDER))
        draw.text((6, 3), title, fill=(255, 255, 255), font=small)
        draw.text(
            (BORDER + 16, HEADER + height + 2 * BORDER + 1), f"step {j}", fill=(235, 235, 235), font=font
        )
        if disturbance is not None and disturbance <= j < disturbance + DISTURBANCE_FLAG_STEPS:
            draw.text(
                (BORDER + 6, HEADER + BORDER + 4),
                "disturbance: object put back",
                fill=(255, 40, 40),
                font=font,
            )
        out.append(np.asarray(panel))
    return out


def _ink(rgb: tuple[int, int, int]) -> tuple[int, int, int]:
    """Black or white text, whichever reads better on `rgb`."""
    return (0, 0, 0) if 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2] > 140 else (255, 255, 255)


def side_by_side(left: list[np.ndarray], right: list[np.ndarray], gap: int = 6) -> list[np.ndarray]:
    """Frame-wise hstack; the shorter list repeats its last frame."""
    n = max(len(left), len(right))
    spacer = np.zeros((left[0].shape[0], gap, 3), dtype=np.uint8)
    return [
        np.concatenate([left[min(i, len(left) - 1)], spacer, right[min(i, len(right) - 1)]], axis=1)
        for i in range(n)
    ]


def overlay_videos(
    policy,
    task: str,
    out_dir: str | os.PathLike,
    episodes: int = 1,
    disturbed: str | None = None,
    seed: int = 0,
    sampler: str | None = None,
    num_inference_steps: int | None = None,
    max_steps: int | None = None,
    workers: int = 2,
    progress: bool = True,
) -> list[dict]:
    """Write out_dir/overlay_ep{k}.mp4 (nominal | disturbed) for k < episodes; returns one
    {"video", "episode", "seed", "nominal": {success, steps}, "disturbed": {...}} per video.

    disturbed: the condition to pair with nominal, e.g. "disturbed:red_cube" (default: the task's
    first disturbance object). seed: the evaluation seed of the evaluation being illustrated.
    """
    disturbed = disturbed or conditions_for(task, "disturbed")[0]
    out_dir = Path(out_dir)
    raw_dir = out_dir / ".overlay_raw"
    try:
        result = evaluate(
            policy,
            task,
            episodes=episodes,
            conditions=["nominal", disturbed],
            workers=workers,
            sampler=sampler,
            num_inference_steps=num_inference_steps,
            seed=seed,
            video_dir=raw_dir,
            videos_per_condition=episodes,
            max_steps=max_steps,
            progress=progress,
        )
        written = []
        for k in range(episodes):
            pair = {
                c: next(e for e in result.episodes if e["condition"] == c and e["episode"] == k)
                for c in ("nominal", disturbed)
            }
            if any(e["video"] is None or not len(e["routing"]["steps"]) for e in pair.values()):
                continue  # a reset that failed or a crashed worker left no video to draw on
            panels = [
                annotate_episode(
                    read_frames(e["video"]),
                    e,
                    result.subtask_names,
                    f"{c}  {'success' if e['success'] else 'fail'}",
                )
                for c, e in pair.items()
            ]
            path = out_dir / f"overlay_ep{k}.mp4"
            with VideoWriter(path, fps=20) as video:
                for frame in side_by_side(*panels):
                    video.add(frame)
            written.append(
                {
                    "video": str(path),
                    "episode": k,
                    "seed": pair["nominal"]["seed"],
                    **{
                        ("nominal" if c == "nominal" else "disturbed"): {
                            "condition": c,
                            "success": e["success"],
                            "steps": e["steps"],
                            "disturbance_step": e["disturbance_step"],
                        }
                        for c, e in pair.items()
                    },
                }
            )
        return written
    finally:
        shutil.rmtree(raw_dir, ignore_errors=True)
