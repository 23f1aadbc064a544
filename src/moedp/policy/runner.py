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

Many runners, one policy call: `predict_chunks(runners)` predicts a chunk for every runner whose
queue is empty in one batched `predict_action` call (two when some carry an override: those go
together with per-sample override weights). Batch row i's initial noise is drawn from runner
i's own generator, so with DDIM (eta 0, deterministic given the noise) a runner's actions do not
depend on which other runners share the call. `moedp eval`, `moedp control`, `moedp demo` (all
through `evaluate`) and `moedp serve` run the policy through this module.
"""

from __future__ import annotations

from collections import deque
from typing import Callable

import numpy as np
import torch

from moedp.policy.moe import RouterOverride, RoutingInfo


class PolicyRunner:
    """One episode's observation window, action queue, override and noise generator."""

    def __init__(self, policy, sampler: str | None = None, num_inference_steps: int | None = None):
        self.policy = policy
        self.sampler, self.num_inference_steps = sampler, num_inference_steps
        config = policy.config
        self.n_obs_steps, self.n_action_steps = config.n_obs_steps, config.n_action_steps
        self.history: deque[dict] = deque(maxlen=self.n_obs_steps)  # oldest first, once an episode has begun
        self.actions: deque[np.ndarray] = deque()  # (Da,) float64 actions still to execute, in order
        self._override: RouterOverride | None = None
        # what the policy is shown: each observation of the window passes through it (None: as
        # observed); like the override it lasts until changed (a controller's demo context)
        self.view: Callable[[dict], dict] | None = None
        self.routing: RoutingInfo | None = None  # of the last prediction, this runner's row: (To, ...)
        self.generator: torch.Generator | None = None  # initial noise; None: torch's global RNG
        self.steps = 0  # observations since reset()
        self.predictions = 0  # chunks predicted since reset()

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
                raise ValueError(f"a runner's override must be for one episode (weights of shape (N,)); "
                                 f"got weights of shape {tuple(weights.shape)}")
        self._override = override

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: forget the observations, the queued actions and the routing (the
        override stays). seed: draw this episode's diffusion noise from
        torch.Generator().manual_seed(seed); None keeps the current generator."""
        self.history.clear()
        self.actions.clear()
        self.routing, self.steps, self.predictions = None, 0, 0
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

    @property
    def needs_prediction(self) -> bool:
        return not self.actions

    def select_action(self, obs: dict) -> np.ndarray:
        """Observe `obs` and return the next action (Da,), predicting a chunk if the queue is empty."""
        self.observe(obs)
        if self.needs_prediction:
            predict_chunks([self])
        return self.actions.popleft()

    def take_actions(self) -> np.ndarray:
        """All queued actions (n, Da), oldest first, emptying the queue (for callers that
        execute a whole chunk at once: `evaluate`'s env workers, the server's chunk method)."""
        actions = np.stack(self.actions) if self.actions else np.zeros((0, self.policy.config.action_dim))
        self.actions.clear()
        return actions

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


def predict_chunks(runners: list[PolicyRunner], generator: torch.Generator | None = None) -> list[PolicyRunner]:
    """Predict one chunk for every runner whose action queue is empty, in one `predict_action`
    call per override group (runners without an override; runners with one, stacked per
    sample); returns those runners. All runners must share one policy, sampler and step count.

    Row i's initial noise comes from runner i's generator. DDPM also draws fresh noise at every
    denoising step, from `generator` (one stream for the whole call), or with none given from
    the runner's own generator when the call holds one runner: so DDPM actions are per-runner
    reproducible at batch 1 (the server), and in a batch only for the same batch composition.
    """
    due = [r for r in runners if r.needs_prediction]
    if not due:
        return []
    first = due[0]
    if any((r.policy, r.sampler, r.num_inference_steps) != (first.policy, first.sampler, first.num_inference_steps)
           for r in due):
        raise ValueError("predict_chunks: the runners must share one policy, sampler and num_inference_steps")
    policy = first.policy
    device = next(policy.parameters()).device
    plain = [r for r in due if r.override is None]
    overridden = [r for r in due if r.override is not None]
    for group in (plain, overridden):
        if not group:
            continue
        windows = [r.window() for r in group]
        obs = {key: torch.stack([w[key] for w in windows]) for key in windows[0]}
        obs = {key: (v.float() if v.is_floating_point() else v).to(device) for key, v in obs.items()}
        override = (RouterOverride(torch.stack([r.override.weights.reshape(-1).float() for r in group]))
                    if group is overridden else None)
        step_generator = generator if generator is not None or len(group) > 1 else group[0].generator
        out = policy.predict_action(obs, override=override, sampler=first.sampler,
                                    num_inference_steps=first.num_inference_steps, generator=step_generator,
                                    noise=torch.stack([r.draw_noise() for r in group]))
        chunk = out.action.detach().cpu().double().numpy()
        for row, runner in enumerate(group):
            runner.actions.extend(chunk[row])
            runner.predictions += 1
            r = out.routing
            runner.routing = None if r is None else RoutingInfo(r.logits[row], r.probs[row], r.indices[row],
                                                                 r.weights[row], r.overridden)
    return due

