"""PNG figures of routing (matplotlib, Agg backend; nothing is shown on screen).

    plot_timeline        router probabilities over one episode (experts on y, env step on x), the
                         dominant expert as white ticks, a band above for the subtask the
                         simulator / demo reported, a line at the disturbance step (Fig. 4, top)
    plot_co_occurrence   expert x subtask matrix: share of each subtask's calls each expert dominated
    plot_utilisation     share of calls each expert dominated, one bar group per record

Colours: subtask s is `subtask_colour(s)` everywhere (timelines, videos); expert e is
`expert_colour(e)` in the videos.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

DONE_COLOUR = (0.6, 0.6, 0.6)  # the simulator's "all subtasks done" index, or an unknown label


def pyplot():
    import matplotlib

    matplotlib.use("Agg")  # headless: CI, workers, ssh
    import matplotlib.pyplot as plt

    return plt


def subtask_colour(index: int, num_subtasks: int) -> tuple[float, float, float]:
    from matplotlib import colormaps

    if not 0 <= index < num_subtasks:
        return DONE_COLOUR
    return tuple(colormaps["Set2"](index % 8)[:3])


def expert_colour(index: int) -> tuple[int, int, int]:
    """A distinct 8-bit RGB colour per expert (tab20 holds 20; beyond that they repeat)."""
    from matplotlib import colormaps

    r, g, b, _ = colormaps["tab20"](index % 20)
    return int(r * 255), int(g * 255), int(b * 255)


def _cell_edges(steps: np.ndarray, end_step: int | None) -> np.ndarray:
    """Edges on the env-step axis: call i covers [steps[i], steps[i+1]); the last one until end_step."""
    steps = np.asarray(steps, dtype=np.float64)
    last = steps[-1] + (steps[-1] - steps[-2] if len(steps) > 1 else 1.0)
    if end_step is not None and end_step > steps[-1]:
        last = float(end_step)
    return np.append(steps, last)


def plot_timeline(
    path: str | os.PathLike,
    probs: np.ndarray,
    subtask: np.ndarray,
    subtask_names: list[str],
    steps: np.ndarray | None = None,
    end_step: int | None = None,
    disturbance_step: int | None = None,
    overridden: np.ndarray | None = None,
    dominant: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """probs (C, N) per call, subtask (C,) labels, steps (C,) env step of each call (default 0..C-1).

    dominant (C,): the expert that carried each call (default: argmax of probs), drawn as white
    ticks, so the decomposition shows even while the router is still far from one-hot.
    """
    plt = pyplot()
    from matplotlib.patches import Patch

    probs, subtask = np.asarray(probs), np.asarray(subtask)
    calls, experts = probs.shape
    if calls == 0:
        raise ValueError(f"{path}: the episode has no router calls to plot")
    steps = np.arange(calls) if steps is None else np.asarray(steps)
    edges = _cell_edges(steps, end_step)
    fig, (band, heat) = plt.subplots(
        2,
        1,
        figsize=(10, 1.2 + 0.22 * experts),
        sharex=True,
        gridspec_kw={"height_ratios": [1, max(3, experts / 3)], "hspace": 0.05},
    )
    s = len(subtask_names)
    colours = np.array([subtask_colour(int(k), s) for k in subtask])[None]  # (1, C, 3)
    band.pcolormesh(edges, [0, 1], colours, shading="flat")
    band.set_yticks([])
    band.set_ylabel("subtask", rotation=0, ha="right", va="center")
    shown = sorted(set(int(k) for k in subtask))
    labels = [subtask_names[k] if 0 <= k < s else "done" for k in shown]
    band.legend(
        [Patch(color=subtask_colour(k, s)) for k in shown],
        labels,
        loc="lower left",
        bbox_to_anchor=(0, 1.02),
        ncol=min(len(shown), 5),
        fontsize=8,
        frameon=False,
    )
    # scaled to the episode's largest probability: a soft router (all ~1/N) would be one flat colour on [0, 1]
    mesh = heat.pcolormesh(
        edges,
        np.arange(experts + 1) - 0.5,
        probs.T,
        cmap="viridis",
        vmin=0,
        vmax=max(float(probs.max()), 1e-6),
        shading="flat",
    )
    centres = (edges[:-1] + edges[1:]) / 2
    dominant = probs.argmax(axis=1) if dominant is None else np.asarray(dominant)
    heat.scatter(
        centres,
        dominant,
        marker="_",
        s=max(4.0, 2000 / calls),
        c="white",
        linewidths=1.2,
        label="dominant expert",
    )
    heat.set_ylabel("expert")
    heat.set_yticks(range(experts))
    heat.tick_params(axis="y", labelsize=7)
    heat.set_xlabel("env step")
    if overridden is not None and np.any(overridden):
        heat.plot(
            centres[np.asarray(overridden)],
            np.full(int(np.sum(overridden)), -0.5),
            "rv",
            ms=4,
            clip_on=False,
            label="override",
        )
    if disturbance_step is not None:
        for ax in (band, heat):
            ax.axvline(disturbance_step, color="red", lw=1.5, ls="--")
        heat.text(disturbance_step, experts - 0.5, " disturbance", color="red", va="bottom", fontsize=8)
    fig.colorbar(mesh, ax=[band, heat], fraction=0.03, pad=0.01, label="router prob.")
    if title:
        fig.suptitle(title, fontsize=10, y=1.0 + 0.02 * max(0, 8 - experts) / 8)
    return _save(fig, plt, path)


def plot_co_occurrence(
    path: str | os.PathLike, counts: np.ndarray, subtask_names: list[str], title: str = ""
) -> Path:
    """counts (N, S): colour = share of the subtask's calls (columns sum to 1), text = the count."""
    plt = pyplot()
    counts = np.asarray(counts, dtype=np.float64)
    experts, s = counts.shape
    shares = counts / np.maximum(counts.sum(axis=0, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(1.6 + 1.1 * s, 1.2 + 0.3 * experts))
    image = ax.imshow(shares, cmap="Blues", vmin=0, vmax=1, aspect="auto")
    for e in range(experts):
        for k in range(s):
            if counts[e, k]:
                ax.text(
                    k,
                    e,
                    f"{int(counts[e, k])}",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if shares[e, k] > 0.6 else "black",
                )
    ax.set_xticks(range(s), subtask_names, rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(experts))
    ax.tick_params(axis="y", labelsize=7)
    ax.set_ylabel("dominant expert")
    fig.colorbar(image, ax=ax, label="share of the subtask's calls")
    ax.set_title(title, fontsize=10)
    return _save(fig, plt, path)


def plot_utilisation(path: str | os.PathLike, utilisation: dict[str, np.ndarray], title: str = "") -> Path:
    """utilisation: {record name: (N,) shares}; one bar group per expert, one bar per record."""
    plt = pyplot()
    names = list(utilisation)
    experts = len(next(iter(utilisation.values())))
    width = 0.8 / len(names)
    fig, ax = plt.subplots(figsize=(max(6, 0.45 * experts * max(1, len(names) / 2)), 3))
    for i, name in enumerate(names):
        ax.bar(np.arange(experts) + (i - (len(names) - 1) / 2) * width, utilisation[name], width, label=name)
    ax.axhline(1 / experts, color="black", lw=0.8, ls=":", label="uniform")
    ax.set_xticks(range(experts))
    ax.set_xlabel("expert")
    ax.set_ylabel("share of calls dominant")
    ax.legend(fontsize=8, frameon=False)
    ax.set_title(title, fontsize=10)
    return _save(fig, plt, path)


def _save(fig, plt, path: str | os.PathLike) -> Path:
    from moedp.atomic import atomic_path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        fig.savefig(f, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
