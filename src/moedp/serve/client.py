"""The client a robot script imports to talk to `moedp serve`::

    from moedp.serve.client import PolicyClient

    with PolicyClient("ws://127.0.0.1:8765", token=None) as policy:
        policy.reset()                            # new episode (seed=S: reproducible noise)
        while running:                            # every step: this step's observation in, one action out
            result = policy.step({"robot0_eef_pos": eef_pos, ..., "agentview_image": rgb_uint8})
            robot.apply(result.action)            # (action_dim,)
        policy.override(skill="pick_red_cube")    # or experts=[3, 5], or None to clear

`step` sends every step's observation, so the policy sees the windows `moedp eval` gives it; a
new chunk is predicted on the server only when the queue of the last one is used up. `act`
returns a whole chunk per call instead (see moedp.serve.server for the window it sees).

Needs only numpy, msgpack and websockets (no torch), so it runs on the robot's computer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from moedp.errors import MoedpError
from moedp.serve.protocol import (
    DEFAULT_MAX_MESSAGE_BYTES,
    DEFAULT_PORT,
    authorization_header,
    pack,
    request,
    unpack,
)


class PolicyServerError(MoedpError, RuntimeError):
    """The server refused a request (error reply) or closed the connection; `kind` says which."""

    def __init__(self, kind: str, message: str):
        super().__init__(f"{kind}: {message}")
        self.kind = kind


@dataclass
class ActResult:
    action: np.ndarray  # (n_action_steps, action_dim) float32, execute in order
    routing: dict[str, Any] | None  # indices / weights (To, k), probs (To, N), overridden; None for DP
    step: int  # observations received since the last reset
    compute_ms: float = 0.0  # time the server spent in the policy (round trip minus this: transport)


@dataclass
class StepResult:
    action: np.ndarray  # (action_dim,) float32, execute now
    routing: dict[str, Any] | None  # of the last prediction (as ActResult.routing); None for DP
    step: int  # observations received since the last reset
    predicted: bool  # this step predicted a new chunk
    queued: int  # actions of that chunk left after this one
    compute_ms: float = 0.0  # policy time of the chunk that took over at this step (0 when none did)
    waited_ms: float = (
        0.0  # time this step waited for the policy (with --prefetch: only when the queue ran dry)
    )
    lag: int | None = None  # steps executed between that chunk's observation and now (0 unless prefetching)


class PolicyClient:
    def __init__(
        self,
        url: str = f"ws://127.0.0.1:{DEFAULT_PORT}",
        token: str | None = None,
        timeout: float = 30.0,
        max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
    ):
        from websockets.exceptions import InvalidStatus
        from websockets.sync.client import connect

        self.timeout = timeout
        self._next_id = 0
        headers = {"Authorization": authorization_header(token)} if token is not None else None
        try:
            self._connection = connect(
                url, max_size=max_message_bytes, open_timeout=timeout, additional_headers=headers
            )
        except InvalidStatus as err:  # 401: missing or wrong token; 503: the server's connection limit
            status = err.response.status_code
            body = err.response.body.decode(errors="replace").strip()
            raise PolicyServerError(
                "unauthorized" if status == 401 else "refused", f"HTTP {status} from {url}: {body}"
            ) from None

    def call(self, method: str, params: dict[str, Any] | None = None) -> dict[str, Any]:
        """Send one request and wait for its reply; PolicyServerError if refused."""
        from websockets.exceptions import ConnectionClosed

        self._next_id += 1
        try:
            self._connection.send(pack(request(method, params, self._next_id)))
            answer = unpack(self._connection.recv(timeout=self.timeout))
        except ConnectionClosed as err:
            reason = err.rcvd.reason if err.rcvd is not None else "no close frame"
            code = err.rcvd.code if err.rcvd is not None else None
            raise PolicyServerError(
                "connection_closed", f"the server closed the connection (code {code}: {reason})"
            ) from None
        refused_unread = answer.get("ok") is False and answer.get("id") is None  # e.g. busy: never decoded
        if answer.get("id") != self._next_id and not refused_unread:
            raise PolicyServerError("protocol", f"reply id {answer.get('id')!r} for request {self._next_id}")
        if not answer.get("ok"):
            error = answer.get("error") or {}
            raise PolicyServerError(error.get("type", "error"), error.get("message", "no message"))
        return _writable(answer["result"])

    def info(self) -> dict[str, Any]:
        """Observation keys and shapes, action size, n_obs_steps / n_action_steps, experts, skills."""
        return self.call("info")

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode: the server forgets this connection's observations and queued
        actions. seed: the episode's noise generator (as `moedp eval` seeds each episode's)."""
        self.call("reset", {"seed": seed})

    def step(self, observation: dict[str, Any]) -> StepResult:
        """This step's observation (low-dim (D,), cameras (H, W, 3) uint8) -> the action to execute now."""
        result = self.call("step", {"observation": _arrays(observation)})
        return StepResult(
            result["action"],
            result["routing"],
            result["step"],
            result["predicted"],
            result["queued"],
            result.get("compute_ms", 0.0),
            result.get("waited_ms", 0.0),
            result.get("lag"),
        )

    def act(self, observation: dict[str, Any], seed: int | None = None) -> ActResult:
        """One observation step (low-dim (D,), cameras (H, W, 3) uint8) -> a new action chunk."""
        result = self.call("act", {"observation": _arrays(observation), "seed": seed})
        return ActResult(result["action"], result["routing"], result["step"], result.get("compute_ms", 0.0))

    def override(
        self, experts: list[int] | dict[int, float] | None = None, skill: str | None = None
    ) -> dict | None:
        """Force experts (indices, or index -> weight), or a skill's experts; neither clears it."""
        if experts is not None and skill is not None:
            raise ValueError("give experts or skill, not both")
        params = (
            {"experts": experts}
            if experts is not None
            else {"skill": skill}
            if skill is not None
            else {"none": True}
        )
        return self.call("override", params)["override"]

    def close(self) -> None:
        self._connection.close()

    def __enter__(self) -> "PolicyClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _arrays(observation: dict[str, Any]) -> dict[str, np.ndarray]:
    return {
        k: np.asarray(v, dtype=np.float32) if not isinstance(v, np.ndarray) else v
        for k, v in observation.items()
    }


def _writable(value: Any) -> Any:
    """Replies decode to read-only views of the message; hand the caller arrays of its own."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, dict):
        return {k: _writable(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_writable(v) for v in value]
    return value
