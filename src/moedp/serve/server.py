"""Serve a trained policy to a robot over WebSocket (msgpack messages, see protocol.py).

Methods (params -> result):

    info      {}                             -> observation keys/shapes, action_dim, n_obs_steps,
                                                n_action_steps, num_experts, skills
    reset     {"seed": int | None}           -> {}            new episode: forget the observations
                                                              and queued actions
    step      {"observation": {key: array}}  -> {"action": (Da,) float32, "step": n, "predicted": bool,
                                                 "queued": q, "compute_ms": t, "waited_ms": w,
                                                 "lag": l | None, "routing": ... | None}
    act       {"observation": {key: array}, "seed": int | None}
                                             -> {"action": (Ta, Da) float32, "step": n, "compute_ms": t,
                                                 "routing": {"indices", "weights", "probs": (To, .),
                                                             "overridden": bool} | None}
    override  exactly one of {"experts": [i, ...] | {i: w}}, {"skill": name}, {"none": true}
                                             -> {"override": {"experts": [...], "weights": [...]} | None}

One observation step per `step` or `act`, without batch or time dims: low-dim keys (D,),
cameras (H, W, 3) uint8. Each connection runs its own `moedp.policy.runner.PolicyRunner`: the
window of the last n_obs_steps observations (the first one repeated until there are enough, as
training and `moedp eval` pad an episode's start), the queue of actions still to execute, and
the override, which lasts until changed (`reset` keeps it).

- `step` (per step, what `moedp eval` does): every observation enters the window; a new chunk is
  predicted only when the queue is empty ("predicted": true, "queued": actions left after this
  one), so a robot that sends every step's observation gives the policy the windows t-1, t of
  `moedp eval`. routing: of the last prediction.
- `step` with prefetching (`PolicyService(prefetch=Q)`, `moedp serve --prefetch Q`): once at
  most Q actions are left after a step, the next chunk is predicted on the worker thread from
  that step's window while the robot goes on stepping; the step after it is done ("predicted":
  true, "lag": steps executed since its observation, whose actions it skips) it takes over the
  queue, replaced or crossfaded (`blend`). A step waits ("waited_ms") only when the queue runs
  dry first: with Q steps of the control loop longer than a prediction, never.
- `act` (per chunk): predicts a new chunk now (the queue is replaced) and returns all of it. The
  window holds the observations of the last n_obs_steps requests, so a client that calls `act`
  once per chunk gives the policy steps t-Ta, t, unlike training; use `step` for that.

Noise: `reset` with a seed, or `act` with one, re-seeds the connection's generator: the next
predictions draw their initial noise from torch.Generator().manual_seed(seed), as `moedp eval`
seeds each episode's with its reset seed (and as an in-process
`policy.predict_action(obs, generator=...)` draws it); without any seed, torch's global RNG.

Policy calls run one at a time on a worker thread (the samplers keep per-call state), and
messages are decoded on other threads, so the event loop keeps answering pings and other
clients while a prediction runs or a large message decodes.

Hostile input: observations holding NaN, inf or values beyond +-MAX_ABS_VALUE are refused
(`bad_request`) before they enter the window, and a non-finite action is never sent (a
`policy_error` instead). With a token, the opening handshake must carry it exactly once (see
protocol.py): a missing or wrong one gets HTTP 401, two or more 400, before any message is read.
Messages are checked within limits before they are decoded (protocol.unpack); a connection
silent for `idle_timeout_s` is closed (code 1000); beyond `max_connections` open at once, new
ones get HTTP 503.

Memory: a connection's next message is read only after the previous one is answered (reading
from its socket is paused meanwhile, so a client that pipelines requests without reading the
replies makes the server hold one request, not all it sent); and requests over
SMALL_REQUEST_BYTES held by all connections together stay within `max_buffered_bytes`: one that
would go past it is answered `busy` at once, before it is decoded. Small requests (a robot's
low-dim or 84x84 camera observations) always fit, so attackers holding the budget cannot lock
a robot out. Freed memory goes back to the system: with glibc, start() gives buffers of 1 MiB
and more mappings of their own (a process-wide mallopt setting: ~14 ms more CPU per 8 MiB
request in page faults, nothing for small ones), and the heap is trimmed when a connection that
sent large requests closes (other C libraries keep freed memory for reuse).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import ctypes
import ctypes.util
import hmac
import math
import threading
import time
from typing import Any

import numpy as np
import torch

from moedp.errors import MoedpError
from moedp.policy.finite import MAX_ABS_VALUE, NonFiniteError, check_finite
from moedp.policy.prefetch import check_prefetch
from moedp.policy.runner import Chunk, ChunkRequest, PolicyRunner, predict_requests
from moedp.serve.protocol import (
    DEFAULT_IDLE_TIMEOUT_S,
    DEFAULT_MAX_BUFFERED_BYTES,
    DEFAULT_MAX_CONNECTIONS,
    DEFAULT_MAX_MESSAGE_BYTES,
    METHODS,
    SMALL_REQUEST_BYTES,
    ProtocolError,
    authorization_header,
    check_token,
    error_reply,
    is_loopback,
    pack,
    reply,
    unpack,
)


class RequestError(MoedpError, ValueError):
    """A request the server refuses (bad params, wrong observation); sent back as an error reply."""

    def __init__(self, message: str, kind: str = "bad_request"):
        super().__init__(message)
        self.kind = kind


class Session:
    """What one connection remembers between requests: a PolicyRunner (the window of the last
    n_obs_steps observations, the action queue, the override, the noise generator)."""

    def __init__(self, runner: PolicyRunner):
        self.runner = runner
        self.override_summary: dict[str, list] | None = None
        self.inflight: asyncio.Future | None = None  # the prefetched chunk being predicted


class PolicyService:
    """The methods of the protocol on one policy, independent of the transport."""

    def __init__(
        self,
        policy,
        skills=None,
        sampler: str | None = None,
        num_inference_steps: int | None = None,
        prefetch: int = 0,
        blend: str = "replace",
        simulated_latency_s: float = 0.0,
    ):
        """prefetch, blend: asynchronous `step` (moedp.policy.runner); ValueError if the policy
        cannot have them. simulated_latency_s: added to every prediction (a slower computer or
        network, for trying a control loop against it)."""
        self.policy = policy.eval()
        self.skills = skills
        self.sampler, self.num_inference_steps = sampler, num_inference_steps
        config = policy.config
        check_prefetch(prefetch, blend, config)
        if not 0 <= simulated_latency_s < math.inf:
            raise ValueError(f"simulated_latency_s must be >= 0 and finite, got {simulated_latency_s!r}")
        self.prefetch, self.blend, self.simulated_latency_s = prefetch, blend, simulated_latency_s
        self.observation_spec = config.observation_spec()
        self.num_experts = config.moe.num_experts if config.moe is not None else 0
        # one worker: predictions are serialised (DDIM/DDPM schedulers are stateful)
        self.executor = concurrent.futures.ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="moedp-policy"
        )

    def new_session(self) -> Session:
        return Session(
            PolicyRunner(self.policy, self.sampler, self.num_inference_steps, self.prefetch, self.blend)
        )

    # -- methods ------------------------------------------------------------------------------------
    def info(self, session: Session, params: dict) -> dict:
        c = self.policy.config
        return {
            "observation": {
                k: {"shape": list(f.shape), "dtype": f.dtype} for k, f in self.observation_spec.items()
            },
            "action_dim": c.action_dim,
            "n_obs_steps": c.n_obs_steps,
            "n_action_steps": c.n_action_steps,
            "horizon": c.horizon,
            "num_experts": self.num_experts,
            "prefetch": self.prefetch,
            "blend": self.blend,
            "skills": list(self.skills.subtask_names) if self.skills is not None else [],
        }

    def reset(self, session: Session, params: dict) -> dict:
        seed = _seed(params)
        session.runner.reset(seed=seed)  # a chunk still being predicted is dropped when it comes
        session.inflight = None
        if seed is None:
            session.runner.generator = None  # fresh noise, as before any seed
        return {}

    def check_observation(self, observation: Any) -> dict[str, torch.Tensor]:
        """One observation step -> {key: tensor}, or RequestError naming the key and what was expected."""
        if not isinstance(observation, dict):
            raise RequestError(
                f"params.observation must be a map of key -> array, got {type(observation).__name__}"
            )
        missing = [k for k in self.observation_spec if k not in observation]
        if missing:
            raise RequestError(f"observation is missing key(s) {missing}; expected {self._expected()}")
        out = {}
        for key, field in self.observation_spec.items():
            value = observation[key]
            if field.is_image:
                if not isinstance(value, np.ndarray) or value.dtype != np.uint8 or value.shape != field.shape:
                    raise RequestError(
                        f"observation {key!r}: expected a uint8 array of shape {field.shape} "
                        f"(H, W, RGB), got {_describe(value)}"
                    )
                out[key] = torch.from_numpy(value.copy())
                continue
            if isinstance(value, list):
                try:  # beyond float32 becomes inf, refused below
                    with np.errstate(over="ignore"):
                        value = np.asarray(value, dtype=np.float32)
                except (TypeError, ValueError):
                    raise RequestError(
                        f"observation {key!r}: expected a list of {field.shape[0]} numbers"
                    ) from None
            if (
                not isinstance(value, np.ndarray)
                or value.dtype.kind not in "fiu"
                or value.shape != field.shape
            ):
                raise RequestError(
                    f"observation {key!r}: expected a numeric array of shape {field.shape}, "
                    f"got {_describe(value)}"
                )
            out[key] = torch.from_numpy(value.astype(np.float32))
        try:  # before the step enters the history, where it would spoil the next To - 1 predictions too
            check_finite(out, "observation")
        except NonFiniteError as err:
            raise RequestError(str(err)) from None
        return out

    def prepare_act(self, session: Session, params: dict) -> None:
        """Validate and record the observation of `act` (event-loop side; cheap)."""
        seed = _seed(params)
        session.runner.observe(self.check_observation(params.get("observation")))
        session.runner.actions.clear()  # `act` always predicts a new chunk
        session.runner.pending, session.inflight = None, None  # and drops a prefetched one
        if seed is not None:
            session.runner.seed(seed)

    def prepare_step(self, session: Session, params: dict) -> None:
        """Validate and record the observation of `step` (event-loop side; cheap)."""
        session.runner.observe(self.check_observation(params.get("observation")))

    def predict(self, request: ChunkRequest) -> tuple[Chunk, float]:
        """The chunk of one request (worker thread) and the milliseconds it took."""
        started = time.perf_counter()
        try:
            chunk = predict_requests([request])[0]
        except (ValueError, KeyError, RuntimeError) as err:
            raise RequestError(f"the policy failed on this observation: {err}", "policy_error") from None
        if self.simulated_latency_s:
            time.sleep(self.simulated_latency_s)
        return chunk, (time.perf_counter() - started) * 1e3  # round trip minus this is transport

    async def act(self, session: Session) -> float:
        """Predict `act`'s chunk (on the worker thread) and queue it; its milliseconds."""
        runner = session.runner
        chunk, compute_ms = await _on(self.executor, self.predict, runner.request_chunk())
        runner.receive_chunk(chunk)
        while len(runner.actions) > runner.n_action_steps:  # a prefetching runner's margin: not `act`'s
            runner.actions.pop()
        return compute_ms

    async def step(self, session: Session) -> dict:
        """The step after `prepare_step`: take a prefetched chunk that is ready (or, with the
        queue empty, wait for it), predict one if the queue is still empty, hand out the next
        action, and start prefetching when at most `prefetch` actions are left."""
        runner = session.runner
        compute_ms, waited = None, 0.0
        inflight = session.inflight
        if inflight is not None and (inflight.done() or runner.needs_prediction):
            session.inflight = None
            try:
                if inflight.done():
                    chunk, ms = inflight.result()
                else:  # the queue ran dry first: the robot waits
                    started = time.perf_counter()
                    chunk, ms = await inflight
                    waited += time.perf_counter() - started
            except BaseException:
                runner.pending = None
                raise
            if runner.receive_chunk(chunk):
                compute_ms = ms
        if runner.needs_prediction:
            started = time.perf_counter()
            chunk, compute_ms = await _on(self.executor, self.predict, runner.request_chunk())
            waited += time.perf_counter() - started
            runner.receive_chunk(chunk)
        result = self.step_result(session, compute_ms, waited * 1e3)
        if runner.wants_prefetch:
            session.inflight = _on(self.executor, self.predict, runner.request_chunk())
            session.inflight.add_done_callback(_retrieve)  # a failure is raised at the next step, or dropped
        return result

    def act_result(self, session: Session, compute_ms: float) -> dict:
        """The chunk `act` predicted: all of it, taken out of the queue."""
        actions = session.runner.take_actions().astype(np.float32)
        return {
            "action": actions,
            "step": session.runner.steps,
            "compute_ms": compute_ms,
            "routing": self._routing(session),
        }

    def step_result(self, session: Session, compute_ms: float | None, waited_ms: float) -> dict:
        """The next action of the queue (`step`); compute_ms: of the chunk that took over at this
        step (None: none did)."""
        runner = session.runner
        action = runner.pop_action().astype(np.float32)
        return {
            "action": action,
            "step": runner.steps,
            "predicted": compute_ms is not None,
            "queued": len(runner.actions),
            "compute_ms": compute_ms or 0.0,
            "waited_ms": waited_ms,
            "lag": runner.last_lag if compute_ms is not None else None,
            "routing": self._routing(session),
        }

    def _routing(self, session: Session) -> dict | None:
        r = session.runner.routing
        if r is None:
            return None
        return {
            "indices": r.indices.cpu().numpy().astype(np.int64),
            "weights": r.weights.float().cpu().numpy(),
            "probs": r.probs.float().cpu().numpy(),
            "overridden": bool(r.overridden),
        }

    def override(self, session: Session, params: dict) -> dict:
        from moedp.policy.moe import RouterOverride

        given = [k for k in ("experts", "skill", "none") if k in params]
        if len(given) != 1:
            raise RequestError(
                "override: give exactly one of params.experts ([i, ...] or {i: weight}), "
                "params.skill (a subtask name) or params.none (true); "
                f"got {_short(sorted(map(str, params)))}"
            )
        if given == ["none"]:
            session.runner.override = session.override_summary = None
            return {"override": None}
        if self.num_experts == 0:
            raise RequestError(
                "override: this policy has no MoE layer (a DP run); only {'none': true} applies"
            )
        if given == ["experts"]:
            weights = self._expert_weights(params["experts"])
        else:
            weights = self._skill_weights(params["skill"])
        try:
            session.runner.override = RouterOverride.experts(
                {int(e): float(w) for e, w in weights.items()}, self.num_experts
            )
        except ValueError as err:
            raise RequestError(f"override: {err}") from None
        session.override_summary = {
            "experts": [int(e) for e in weights],
            "weights": [float(w) for w in weights.values()],
        }
        return {"override": session.override_summary}

    def _expert_weights(self, experts: Any) -> dict[int, float]:
        """params.experts ([i, ...] shares the weight equally, {i: w} as given) -> {index: weight}.
        Booleans are not indices or weights (msgpack keeps them apart; Python would take True as 1)."""
        if isinstance(experts, list):
            indices = experts
        elif isinstance(experts, dict):
            indices = list(experts)
        else:
            raise RequestError(
                "override: params.experts must be a list of indices or a map index -> "
                f"weight, got {_describe(experts)}"
            )
        if not indices or not all(_is_int(e) for e in indices):
            raise RequestError(
                "override: params.experts must name integer experts in "
                f"[0, {self.num_experts}), got {_short(experts)}"
            )
        if len(set(indices)) != len(indices):
            raise RequestError(f"override: params.experts names an expert twice: {_short(experts)}")
        if isinstance(experts, list):
            return {e: 1.0 / len(experts) for e in experts}
        for e, w in experts.items():
            numeric = isinstance(w, (int, float)) and not isinstance(w, bool)
            if not numeric or not 0 <= w <= MAX_ABS_VALUE:  # False for NaN
                raise RequestError(
                    f"override: the weight of expert {e} must be finite and non-negative, "
                    f"at most {MAX_ABS_VALUE:g}, got {_short(w)}"
                )
        return {e: float(w) for e, w in experts.items()}

    def _skill_weights(self, skill: Any) -> dict[int, float]:
        """A subtask's skill-map experts (at most top_k), weighted by their share, as `moedp control` does."""
        from moedp.skills.skill_map import SkillMapError

        if self.skills is None:
            raise RequestError(
                "override: this run has no skill map (RUN/skill_map.json); make it with "
                "`moedp analyze --run RUN`, or override by expert index"
            )
        if not isinstance(skill, str):
            raise RequestError(
                f"override: params.skill must be a subtask name (a string), got {_describe(skill)}"
            )
        try:
            shares = self.skills.shares_for(skill)
        except SkillMapError as err:
            raise RequestError(f"override: {err}") from None
        if not shares:
            raise RequestError(f"override: the skill map has no expert for subtask {skill!r}")
        shares = dict(list(shares.items())[: self.policy.config.moe.top_k])
        total = sum(shares.values())
        return {e: s / total for e, s in shares.items()}

    def _expected(self) -> str:
        return (
            "{"
            + ", ".join(
                f"{k}: {f.shape} {'uint8' if f.is_image else 'float'}"
                for k, f in self.observation_spec.items()
            )
            + "}"
        )

    def close(self) -> None:
        self.executor.shutdown(wait=True)


def _on(executor, fn, *args) -> asyncio.Future:
    return asyncio.get_running_loop().run_in_executor(executor, fn, *args)


def _retrieve(future: asyncio.Future) -> None:
    """Mark a prefetch's failure as seen: it is raised at the next step, or the session ended."""
    if not future.cancelled():
        future.exception()


def _seed(params: dict) -> int | None:
    seed = params.get("seed")
    if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**63):
        raise RequestError(f"params.seed must be a non-negative integer or null, got {_short(seed)}")
    return seed


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _short(value: Any, limit: int = 80) -> str:
    """repr of a client's value for an error message, cut short (a message may be 8 MiB)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"{value.dtype} array of shape {value.shape}"
    return type(value).__name__


class PolicyServer:
    """WebSocket transport for a PolicyService. `start()` runs it on a background thread,
    `wait()` blocks until it stops, `stop()` stops it (the CLI, tests and notebooks alike)."""

    def __init__(
        self,
        service: PolicyService,
        host: str = "127.0.0.1",
        port: int = 0,
        token: str | None = None,
        max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
        idle_timeout_s: float = DEFAULT_IDLE_TIMEOUT_S,
        max_connections: int = DEFAULT_MAX_CONNECTIONS,
        max_buffered_bytes: int | None = None,
    ):
        if not is_loopback(host) and not token:
            raise ValueError(
                f"--host {host}: serving beyond this machine needs "
                "--token (every connection must present it); "
                "bind to 127.0.0.1 for local use"
            )
        if token is not None:
            check_token(token)
        if max_buffered_bytes is None:  # room for two of the largest requests at least
            max_buffered_bytes = max(DEFAULT_MAX_BUFFERED_BYTES, 2 * max_message_bytes)
        for name, value in (
            ("max_message_bytes", max_message_bytes),
            ("idle_timeout_s", idle_timeout_s),
            ("max_connections", max_connections),
            ("max_buffered_bytes", max_buffered_bytes),
        ):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < math.inf:
                raise ValueError(f"{name} must be > 0 and finite, got {value!r}")
        if not isinstance(port, int) or isinstance(port, bool) or not 0 <= port <= 65535:
            raise ValueError(f"port must be an integer in [0, 65535] (0: any free one), got {port!r}")
        self.service, self.host, self.port = service, host, port
        # the header as the handshake parser keeps it (raw bytes as surrogates), compared as bytes
        # (hmac.compare_digest refuses non-ASCII str)
        self._authorization = authorization_header(token).encode() if token else None
        self.max_message_bytes, self.idle_timeout_s, self.max_connections = (
            max_message_bytes,
            idle_timeout_s,
            max_connections,
        )
        self.max_buffered_bytes = max_buffered_bytes
        self.buffered_bytes = 0  # large requests held now, all connections together (event-loop side)
        # decoding runs off the event loop, beside (not behind) the policy worker
        self._decoder = concurrent.futures.ThreadPoolExecutor(
            max_workers=2, thread_name_prefix="moedp-decode"
        )
        self._websocket_server = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stopped: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _process_request(self, connection, request):
        """Opening handshake: a missing or wrong token gets HTTP 401, two or more Authorization
        headers 400, a connection beyond the cap 503, all before any message is read."""
        from http import HTTPStatus

        if self._authorization is not None:
            headers = request.headers.get_all("Authorization")
            if len(headers) > 1:  # which one would count is anyone's guess: refuse, as a proxy would
                return connection.respond(
                    HTTPStatus.BAD_REQUEST, f"moedp serve: {len(headers)} Authorization headers; send one\n"
                )
            given = (headers[0] if headers else "").encode("ascii", "surrogateescape")
            if not hmac.compare_digest(given, self._authorization):
                return connection.respond(HTTPStatus.UNAUTHORIZED, "moedp serve: missing or wrong token\n")
        # open (authenticated) connections; the one asking is not open yet
        if len(self._websocket_server.connections) >= self.max_connections:
            return connection.respond(
                HTTPStatus.SERVICE_UNAVAILABLE,
                f"moedp serve: {self.max_connections} connections already open (the limit)\n",
            )
        return None

    async def _handle(self, connection) -> None:
        from websockets.exceptions import ConnectionClosed

        session = self.service.new_session()
        received_large = False
        try:
            while True:
                _reading(connection, True)
                try:
                    data = await asyncio.wait_for(connection.recv(), self.idle_timeout_s)
                except TimeoutError:
                    await connection.close(1000, f"idle for {self.idle_timeout_s:g} s")
                    return
                # nothing more is read from this client until this request is answered, however
                # many it sent: its socket buffers fill and its own sends block
                _reading(connection, False)
                size = len(data) if len(data) > SMALL_REQUEST_BYTES else 0
                received_large = received_large or size > 0
                if self.buffered_bytes + size > self.max_buffered_bytes:
                    del data  # refused unread: what is held stays within the budget
                    answer = error_reply(
                        None,
                        "busy",
                        (
                            f"the server holds {self.buffered_bytes / 2**20:.1f} MiB of requests over "
                            f"{SMALL_REQUEST_BYTES // 1024} KiB (the limit is "
                            f"{self.max_buffered_bytes / 2**20:g} MiB); retry, or send a smaller one"
                        ),
                    )
                else:
                    self.buffered_bytes += size
                    holder = [data]
                    del data  # _answer drops the bytes once decoded
                    try:
                        answer = await self._answer(session, holder)
                    finally:
                        self.buffered_bytes -= size
                await connection.send(pack(answer))
        except ConnectionClosed:  # a client that vanished mid-request: drop its session only
            pass
        finally:
            if session.inflight is not None:  # its chunk is of no use to anyone now
                session.inflight.cancel()
            if received_large:  # hand the freed buffers back (in the background: it takes a few ms)
                try:
                    asyncio.get_running_loop().run_in_executor(self._decoder, _trim_heap)
                except RuntimeError:  # the server is stopping: the process is about to end anyway
                    pass

    async def _answer(self, session: Session, holder: list) -> dict:
        """The reply to the request in holder[0], which is emptied once decoded (so that the
        request's bytes are freed while a prediction runs)."""
        request_id = None
        try:
            message = await asyncio.get_running_loop().run_in_executor(self._decoder, unpack, holder.pop())
            request_id = message.get("id")
            method, params = message.get("method"), message.get("params", {})
            if method not in METHODS:
                raise RequestError(f"unknown method {_short(method)}; expected one of {list(METHODS)}")
            if not isinstance(params, dict):
                raise RequestError(f"params must be a map, got {type(params).__name__}")
            if method == "act":
                self.service.prepare_act(session, params)
                del message, params  # the observation now lives in the session's window
                result = self.service.act_result(session, await self.service.act(session))
            elif method == "step":
                self.service.prepare_step(session, params)
                del message, params
                result = await self.service.step(session)
            else:
                result = getattr(self.service, method)(session, params)
            return reply(request_id, result)
        except ProtocolError as err:
            return error_reply(request_id, "bad_request", str(err))
        except RequestError as err:
            return error_reply(request_id, err.kind, str(err))
        except Exception as err:  # a bug must cost one reply, not the connection or the server
            return error_reply(request_id, "internal_error", f"{type(err).__name__}: {err}")

    async def _serve(self) -> None:
        from websockets.asyncio.server import serve

        self._stopped = asyncio.Event()
        # max_queue=1: websockets' own read-ahead, a backstop to _reading's pause. No compression:
        # arrays barely shrink, and with permessage-deflate one 256 KiB read could inflate into
        # dozens of max_size messages before anything is paused
        async with serve(
            self._handle,
            self.host,
            self.port,
            max_size=self.max_message_bytes,
            max_queue=1,
            compression=None,
            process_request=self._process_request,
        ) as server:
            self._websocket_server = server
            self.port = server.sockets[0].getsockname()[1]  # the real one when port 0 was asked
            self._ready.set()
            await self._stopped.wait()

    def wait(self) -> None:
        """Block until the server stops (Ctrl-C reaches the caller)."""
        while self._thread is not None and self._thread.is_alive():
            self._thread.join(0.5)

    def start(self, timeout: float = 10.0) -> "PolicyServer":
        _tune_heap()

        def main():
            self._loop = asyncio.new_event_loop()
            try:
                self._loop.run_until_complete(self._serve())
            except BaseException as err:  # e.g. the port is taken: report it to start()
                self._error = err
                self._ready.set()
            finally:
                self._loop.close()

        self._thread = threading.Thread(target=main, name="moedp-serve", daemon=True)
        self._thread.start()
        self._ready.wait(timeout)
        if self._error is not None:
            raise self._error
        if not self._ready.is_set():
            raise TimeoutError(f"the policy server did not start within {timeout} s")
        return self

    def stop(self) -> None:
        if self._loop is not None and self._stopped is not None and self._loop.is_running():
            self._loop.call_soon_threadsafe(self._stopped.set)
        if self._thread is not None:
            self._thread.join(10)
        self._decoder.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> "PolicyServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def _reading(connection, on: bool) -> None:
    """Pause or resume reading from a connection's socket. websockets pauses reading on its own
    only once max_queue frames wait; this pauses it while a request is being answered. Resuming
    leaves a pause of websockets' own (its queue still full) in place. Without these attributes
    (another websockets version), max_queue alone bounds what is read ahead."""
    transport, assembler = getattr(connection, "transport", None), getattr(connection, "recv_messages", None)
    if transport is None or assembler is None or transport.is_closing():
        return
    if not on:
        transport.pause_reading()
    elif not getattr(assembler, "paused", False):
        transport.resume_reading()


M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter
LARGE_ALLOCATION_BYTES = 2**20


def _tune_heap() -> None:
    """Serve buffers of LARGE_ALLOCATION_BYTES and more with their own mappings, given back to
    the system when freed. By default glibc raises that threshold to the largest block freed so
    far (up to 32 MiB), after which a client's 8 MiB requests are carved out of the heaps of
    several threads and stay there, fragmented, long after they are freed (the process-wide
    setting costs a few page faults per large request, nothing for small ones)."""
    libc = _libc()
    if libc is not None and hasattr(libc, "mallopt"):
        libc.mallopt(M_MMAP_THRESHOLD, LARGE_ALLOCATION_BYTES)


def _trim_heap() -> None:
    """Return freed heap memory to the system (glibc keeps freed buffers of a few MiB for reuse,
    in every thread's arena, so a burst of large requests would stay in the RSS)."""
    libc = _libc()
    if libc is not None:
        libc.malloc_trim(0)


_LIBC: list = []


def _libc():
    if not _LIBC:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            _LIBC.append(libc if hasattr(libc, "malloc_trim") else None)
        except OSError:
            _LIBC.append(None)
    return _LIBC[0]
