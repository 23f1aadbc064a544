"""Step-wise execution of a DiffusionPolicy over an episode (LeRobot's `reset()` / `select_action(obs)`).

    runner = PolicyRunner(policy)
    runner.reset(seed=episode_seed)             # new episode: its own noise generator
    while not done:
        obs, done = env.step(runner.select_action(obs))   # a new chunk only when the queue is empty

A runner keeps the window of the last `n_obs_steps` observations (the episode's first
observation repeated until there are enough: the padding training's windows and `moedp eval`
use) and the queue of actions still to execute (`n_action_steps` of each predicted chunk). It
carries the router override of its episode, an optional view of the observations (what a
controller shows the policy) and the routing of its last prediction.

Asynchronous inference (`prefetch` > 0): the next chunk is asked for while the current one
still executes, as soon as at most `prefetch` actions are left in the queue, with the window of
that moment (`request_chunk`); whoever runs the prediction hands it back with `receive_chunk`,
which drops the actions for steps already executed meanwhile and blends or replaces the rest of
the queue. `select_action` does this in-process with the chunk arriving one step after it was
asked for (the earliest a robot could use it: the action of the step it was asked at came from
the queue); `moedp serve --prefetch` runs the prediction on a worker thread while the robot
keeps stepping. A prefetching runner keeps `n_action_steps + prefetch + 1` actions of each chunk
(from the newest observation's step on, at most what the horizon holds), so it asks for a chunk
once every `n_action_steps` steps, as the synchronous one does, and a chunk that takes up to
`prefetch` steps to arrive never leaves the queue empty.

Many runners, one policy call: `predict_chunks(runners)` predicts a chunk for every runner whose
queue is empty in one batched `predict_action` call (two when some carry an override: those go
together with per-sample override weights). Batch row i's initial noise is drawn from runner
i's own generator, so with DDIM (eta 0, deterministic given the noise) a runner's actions do not
depend on which other runners share the call. `moedp eval`, `moedp control`, `moedp demo` (all
through `evaluate`) and `moedp serve` run the policy through this module.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from moedp.policy.moe import RouterOverride, RoutingInfo
from moedp.policy.prefetch import check_prefetch


@dataclass
class ChunkRequest:
    """What one prediction needs, taken from a runner at one moment (safe to predict on another
    thread while the runner keeps stepping)."""

    runner: "PolicyRunner"
    window: dict[str, torch.Tensor]  # {key: (To, ...)}
    noise: torch.Tensor  # (H, Da)
    override: RouterOverride | None
    first_step: int  # the episode step of the window's newest observation: the chunk's first action is for it


@dataclass
class Chunk:
    """A predicted chunk for one request: the actions it keeps and the routing of its row."""

    request: ChunkRequest
    actions: np.ndarray  # (L, Da) float64, for steps first_step, first_step + 1, ...
    routing: RoutingInfo | None


class PolicyRunner:
    """One episode's observation window, action queue, override and noise generator."""

    def __init__(
        self,
        policy,
        sampler: str | None = None,
        num_inference_steps: int | None = None,
        prefetch: int = 0,
        blend: str = "replace",
    ):
        self.policy = policy
        self.sampler, self.num_inference_steps = sampler, num_inference_steps
        config = policy.config
        check_prefetch(prefetch, blend, config)
        self.prefetch, self.blend = prefetch, blend
        self.n_obs_steps, self.n_action_steps = config.n_obs_steps, config.n_action_steps
        self.chunk_length = self.n_action_steps + prefetch + 1 if prefetch else self.n_action_steps
        self.history: deque[dict] = deque(maxlen=self.n_obs_steps)  # oldest first, once an episode has begun
        self.actions: deque[np.ndarray] = deque()  # (Da,) float64 actions still to execute, in order
        self._override: RouterOverride | None = None
        # what the policy is shown: each observation of the window passes through it (None: as
        # observed); like the override it lasts until changed (a controller's demo context)
        self.view: Callable[[dict], dict] | None = None
        self.routing: RoutingInfo | None = None  # of the last prediction, this runner's row: (To, ...)
        self.generator: torch.Generator | None = None  # initial noise; None: torch's global RNG
        self.steps = 0  # observations since reset()
        self.executed = 0  # actions handed out since reset()
        # the step of the newest observation: actions handed out before it came (callers that
        # observe only the last To observations of a chunk, as `evaluate`, count right too)
        self.newest_step = 0
        self.predictions = 0  # chunks received since reset()
        self.pending: ChunkRequest | None = None  # asked for, not yet received
        self.last_lag: int | None = (
            None  # steps executed between the last received chunk's request and its arrival
        )

    @property
    def override(self) -> RouterOverride | None:
        """The router override of this runner's predictions: lasts until changed (reset() keeps
        it). It must be for one episode: weights of shape (N,) (or (1, N)); ValueError otherwise."""
        return self._override

    @override.setter
    def override(self, override: RouterOverride | None) -> None:
        if override is not None:
            weights = override.weights
            if not (weights.ndim == 1 or (weights.ndim == 2 and weights.shape[0] == 1)):
                raise ValueError(
                    f"a runner's override must be for one episode (weights of shape (N,)); "
                    f"got weights of shape {tuple(weights.shape)}"
                )
        self._override = override

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: forget the observations, the queued actions and the routing (the
        override stays). seed: draw this episode's diffusion noise from
        torch.Generator().manual_seed(seed); None keeps the current generator."""
        self.history.clear()
        self.actions.clear()
        self.routing, self.steps, self.executed, self.newest_step, self.predictions = None, 0, 0, 0, 0
        self.pending, self.last_lag = None, None  # a chunk still on its way is dropped when it comes
        if seed is not None:
            self.seed(seed)

    def seed(self, seed: int) -> None:
        """The next predictions draw their noise from torch.Generator().manual_seed(seed)."""
        self.generator = torch.Generator().manual_seed(int(seed))

    def observe(self, obs: dict) -> None:
        """Add one observation step ({key: array or tensor}, no batch or time dims). The first
        of an episode fills the whole window, as Diffusion Policy pads an episode's start."""
        if not self.history:
            self.history.extend([obs] * self.n_obs_steps)
        else:
            self.history.append(obs)
        self.steps += 1
        self.newest_step = self.executed

    @property
    def needs_prediction(self) -> bool:
        return not self.actions

    @property
    def wants_prefetch(self) -> bool:
        """A prefetching runner with at most `prefetch` actions left and no chunk on its way."""
        return self.prefetch > 0 and self.pending is None and len(self.actions) <= self.prefetch

    def select_action(self, obs: dict) -> np.ndarray:
        """Observe `obs` and return the next action (Da,), predicting a chunk if the queue is
        empty. Prefetching: the chunk asked for at the last step arrives now (it was predicted
        from that step's window), and the next is asked for once `prefetch` actions are left."""
        self.observe(obs)
        if self.pending is not None:
            self.receive_chunk(predict_requests([self.pending])[0])
        if self.needs_prediction:
            predict_chunks([self])
        action = self.pop_action()
        if self.wants_prefetch:
            self.request_chunk()
        return action

    def pop_action(self) -> np.ndarray:
        """The next queued action (Da,), counted as executed."""
        self.executed += 1
        return self.actions.popleft()

    def take_actions(self) -> np.ndarray:
        """All queued actions (n, Da), oldest first, emptying the queue (for callers that
        execute a whole chunk at once: `evaluate`'s env workers, the server's chunk method)."""
        actions = np.stack(self.actions) if self.actions else np.zeros((0, self.policy.config.action_dim))
        self.executed += len(self.actions)
        self.actions.clear()
        return actions

    def request_chunk(self) -> ChunkRequest:
        """Take what the next prediction needs now (window, noise, override) and mark it pending."""
        self.pending = ChunkRequest(self, self.window(), self.draw_noise(), self.override, self.newest_step)
        return self.pending

    def receive_chunk(self, chunk: Chunk) -> bool:
        """Queue a predicted chunk: its actions from the first step not yet executed on, replacing
        or crossfading into what is still queued. False (and nothing changes) for a chunk whose
        request is no longer pending (a reset came in between)."""
        if chunk.request is not self.pending:
            return False
        self.pending = None
        lag = self.executed - chunk.request.first_step  # its first actions are for steps already executed
        fresh = chunk.actions[lag:]
        if len(fresh):
            if self.blend == "crossfade" and self.actions:
                fresh = fresh.copy()
                both = min(len(self.actions), len(fresh))
                weight = (np.arange(1, both + 1) / (both + 1))[:, None]  # the new chunk's share, rising
                fresh[:both] = (1 - weight) * np.stack(list(self.actions)[:both]) + weight * fresh[:both]
            self.actions = deque(fresh)
        self.predictions += 1
        self.routing, self.last_lag = chunk.routing, lag
        return True

    def window(self) -> dict[str, torch.Tensor]:
        """The policy input of the next prediction: {key: (To, ...)}."""
        if not self.history:
            raise ValueError("no observation yet: call observe(obs) (or select_action(obs)) after reset()")
        steps = list(self.history) if self.view is None else [self.view(step) for step in self.history]
        return {key: torch.stack([torch.as_tensor(step[key]) for step in steps]) for key in steps[-1]}

    def draw_noise(self) -> torch.Tensor:
        """The initial noise (H, Da) of this runner's next prediction."""
        config = self.policy.config
        return torch.randn((config.horizon, config.action_dim), generator=self.generator)


def predict_chunks(
    runners: list[PolicyRunner], generator: torch.Generator | None = None
) -> list[PolicyRunner]:
    """Predict one chunk for every runner whose action queue is empty, in one `predict_action`
    call per override group (`predict_requests`), and queue it; returns those runners."""
    due = [r for r in runners if r.needs_prediction]
    for chunk in predict_requests([r.request_chunk() for r in due], generator):
        chunk.request.runner.receive_chunk(chunk)
    return due


def predict_requests(requests: list[ChunkRequest], generator: torch.Generator | None = None) -> list[Chunk]:
    """The chunks of `requests`, in order, in one `predict_action` call per override group
    (requests without an override; requests with one, stacked per sample). Reads only the
    requests and the policy, so it may run on another thread than the runners'. All runners must
    share one policy, sampler and step count.

    Row i's initial noise is request i's (drawn from its runner's generator). DDPM also draws
    fresh noise at every denoising step, from `generator` (one stream for the whole call), or
    with none given from the runner's own generator when the call holds one request: so DDPM
    actions are per-runner reproducible at batch 1 (the server), and in a batch only for the
    same batch composition.
    """
    if not requests:
        return []
    first = requests[0].runner
    if any(
        (r.runner.policy, r.runner.sampler, r.runner.num_inference_steps)
        != (first.policy, first.sampler, first.num_inference_steps)
        for r in requests
    ):
        raise ValueError("predict_chunks: the runners must share one policy, sampler and num_inference_steps")
    policy = first.policy
    device = next(policy.parameters()).device
    start = policy.config.n_obs_steps - 1
    chunks: dict[int, Chunk] = {}
    plain = [i for i, r in enumerate(requests) if r.override is None]
    overridden = [i for i, r in enumerate(requests) if r.override is not None]
    for group in (plain, overridden):
        if not group:
            continue
        batch = [requests[i] for i in group]
        obs = {key: torch.stack([r.window[key] for r in batch]) for key in batch[0].window}
        obs = {key: (v.float() if v.is_floating_point() else v).to(device) for key, v in obs.items()}
        override = (
            RouterOverride(torch.stack([r.override.weights.reshape(-1).float() for r in batch]))
            if group is overridden
            else None
        )
        step_generator = generator if generator is not None or len(batch) > 1 else batch[0].runner.generator
        out = policy.predict_action(
            obs,
            override=override,
            sampler=first.sampler,
            num_inference_steps=first.num_inference_steps,
            generator=step_generator,
            noise=torch.stack([r.noise for r in batch]),
        )
        # the action for the newest observation's step and the next ones: n_action_steps
        # (predict_action's chunk), plus the prefetch margin from the rest of the horizon
        predicted = out.action_pred.detach().cpu().double().numpy()
        r = out.routing
        for row, (i, request) in enumerate(zip(group, batch)):
            length = request.runner.chunk_length
            routing = (
                None
                if r is None
                else RoutingInfo(r.logits[row], r.probs[row], r.indices[row], r.weights[row], r.overridden)
            )
            chunks[i] = Chunk(request, predicted[row, start : start + length], routing)
    return [chunks[i] for i in range(len(requests))]
