"""A vision-language model directs the policy (the paper's VLM_Control, Fig. 2, Table 3).

Two stages, against any OpenAI-compatible chat-completions server with image input (a local vLLM
or Ollama, or a hosted API): POST {url}/chat/completions with text and
{"type": "image_url", "image_url": {"url": "data:image/png;base64,..."}} parts.

1. Skill summarisation (once per run, cached in RUN/vlm_knowledge.json): frames of one training
   demo, each annotated with the subtask in progress and the expert the router activated there,
   go to the VLM, which writes a textual knowledge base of the skills.
2. Task execution: every `every` policy calls, the goal (the commanded order in words), the
   knowledge base and the current camera image go to the VLM; its reply names the skill
   (subtask) to run, whose skill-map experts are then forced until the next query.

The reply is read as JSON when it contains any ({"subtask": "place_red_cube"} or a number),
else as the last subtask name (or "subtask N") in the text. A timeout, an HTTP error, an
unreachable server or an unreadable reply leaves the router in charge until the next query,
is logged, and is counted per episode; nothing of it stops the rollouts.
Settings come from the arguments or the environment: MOEDP_VLM_URL, MOEDP_VLM_MODEL,
MOEDP_VLM_API_KEY.

The endpoint is not trusted: only http(s) URLs; redirects are refused (the API key never goes
to another address); `timeout_s` bounds the whole call, however slowly the server trickles;
bodies over MAX_BODY_BYTES are refused; any reply, however odd, is a counted fallback at worst.
"""

from __future__ import annotations

import hashlib
import http.client
import json
import logging
import os
import re
import socket
import threading
import time
import urllib.parse
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from moedp import sim
from moedp.analysis.demos import route_demos
from moedp.atomic import atomic_path
from moedp.control.base import Command, SkillController
from moedp.control.frames import png_data_url
from moedp.control.order import ControlError, describe_subtasks
from moedp.data.hdf5 import DemoFile
from moedp.errors import MoedpError
from moedp.run_folder import RunFolder

log = logging.getLogger(__name__)

PROMPT_VERSION = 1  # bump when the prompts change, so cached knowledge bases are rebuilt
ENV_URL, ENV_MODEL, ENV_KEY = "MOEDP_VLM_URL", "MOEDP_VLM_MODEL", "MOEDP_VLM_API_KEY"
FAILURE_KINDS = ("timeout", "http_error", "unreachable", "malformed")
MAX_LOGGED_ERRORS = 20
MAX_BODY_BYTES = 4 * 2**20  # a chat completion is a few KB; a knowledge base a few tens
MAX_KNOWLEDGE_CHARS = 20_000  # what of a knowledge base goes into each execution prompt
MAX_REPLY_CHARS = 20_000  # what of a reply is parsed (an answer is one short JSON object)
MAX_TIMEOUT_S = 86_400.0  # a day: no answer is worth a longer wait, and the timer's C type has a bound


@dataclass
class VLMSettings:
    url: str  # base URL, e.g. http://127.0.0.1:8000/v1 (".../chat/completions" is appended)
    model: str
    api_key: str | None = None
    timeout_s: float = 30.0
    every: int = 5  # policy calls between queries
    camera: str = "agentview"
    size: int = 256  # pixels of the square frames sent
    max_tokens: int = 400

    def __post_init__(self) -> None:
        # a timer and a socket timeout take the deadline: inf or NaN would overflow one or never fire
        timeout = self.timeout_s
        if (
            isinstance(timeout, bool)
            or not isinstance(timeout, (int, float))
            or not 0 < timeout <= MAX_TIMEOUT_S
        ):  # also refuses NaN and inf
            raise ControlError(
                f"--vlm-timeout must be a number of seconds in (0, {MAX_TIMEOUT_S:g}], got {timeout!r}"
            )
        for name, option, unit in (
            ("every", "--vlm-every", " policy call"),
            ("size", "--vlm-size", " pixel"),
            ("max_tokens", "max_tokens", ""),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ControlError(f"{option} must be >= 1{unit} (an integer), got {value!r}")

    @classmethod
    def resolve(
        cls, url: str | None = None, model: str | None = None, api_key: str | None = None, **options
    ) -> "VLMSettings":
        """Arguments first, then MOEDP_VLM_URL / MOEDP_VLM_MODEL / MOEDP_VLM_API_KEY."""
        url, model = url or os.environ.get(ENV_URL), model or os.environ.get(ENV_MODEL)
        if not url:
            raise ControlError(
                f"--vlm-url (or {ENV_URL}) is required for the vlm controller: the base URL of an "
                "OpenAI-compatible server, e.g. http://127.0.0.1:8000/v1"
            )
        if not model:
            raise ControlError(
                f"--vlm-model (or {ENV_MODEL}) is required for the vlm controller: the model name "
                "the server serves, e.g. Qwen/Qwen2.5-VL-7B-Instruct"
            )
        settings = cls(url.rstrip("/"), model, api_key or os.environ.get(ENV_KEY) or None, **options)
        if not _is_http_url(settings.url):
            raise ControlError(
                f"--vlm-url {settings.url!r}: expected an http:// or https:// URL with a host, "
                "e.g. http://127.0.0.1:8000/v1"
            )
        return settings


def _is_http_url(url: str) -> bool:
    parsed = urllib.parse.urlsplit(url)
    try:
        parsed.port  # noqa: B018  (raises ValueError for a port that is not a number)
    except ValueError:
        return False
    return parsed.scheme in ("http", "https") and bool(parsed.hostname)


class VLMFailure(MoedpError):
    """A query that produced no usable answer; `kind` is one of FAILURE_KINDS."""

    def __init__(self, kind: str, detail: str):
        super().__init__(f"{kind}: {detail}")
        self.kind, self.detail = kind, detail


class ChatClient:
    """Minimal chat-completions client on http.client (no dependency), with an overall deadline."""

    def __init__(self, settings: VLMSettings):
        self.settings = settings
        self.endpoint = settings.url + "/chat/completions"

    def complete(self, messages: list[dict]) -> str:
        """The text of the first choice; raises VLMFailure (and nothing else)."""
        s = self.settings
        body = json.dumps(
            {"model": s.model, "messages": messages, "temperature": 0.0, "max_tokens": s.max_tokens}
        ).encode()
        headers = {"Content-Type": "application/json"}
        if s.api_key:
            headers["Authorization"] = f"Bearer {s.api_key}"
        try:
            status, raw, location = self._post(body, headers)
        except VLMFailure:
            raise
        except (TimeoutError, socket.timeout):
            raise VLMFailure("timeout", f"no answer from {self.endpoint} in {s.timeout_s:g} s") from None
        except (ConnectionError, OSError) as err:  # refused, reset, or closed mid-answer (or at the deadline)
            raise VLMFailure("unreachable", f"{self.endpoint}: {type(err).__name__}: {err}") from None
        except (http.client.HTTPException, ValueError) as err:  # a bad status line, a truncated body
            raise VLMFailure("malformed", f"{self.endpoint}: {type(err).__name__}: {err}") from None
        if 300 <= status < 400:
            raise VLMFailure(
                "http_error",
                f"HTTP {status} from {self.endpoint}: redirect to {location!r} refused "
                "(the API key goes to the configured URL only)",
            )
        if status != 200:
            detail = raw[:300].decode(errors="replace").strip()
            raise VLMFailure("http_error", f"HTTP {status} from {self.endpoint}: {detail}")
        return chat_content(raw)

    def _post(self, body: bytes, headers: dict[str, str]) -> tuple[int, bytes, str | None]:
        """(status, body, Location) of one POST, all within timeout_s: a timer shuts the socket
        at the deadline, so a server trickling bytes cannot hold the call past it."""
        s = self.settings
        deadline = time.monotonic() + s.timeout_s
        url = urllib.parse.urlsplit(self.endpoint)
        kind = http.client.HTTPSConnection if url.scheme == "https" else http.client.HTTPConnection
        connection = kind(url.hostname, url.port, timeout=s.timeout_s)
        expired = threading.Event()
        sockets = []  # the connection's socket (http.client hands it to the response and forgets it)

        def expire() -> None:
            expired.set()
            for sock in sockets:
                try:
                    sock.shutdown(socket.SHUT_RDWR)  # a blocked read returns at once
                except OSError:
                    pass

        timer = threading.Timer(s.timeout_s, expire)
        timer.daemon = True
        timer.start()
        try:
            path = url.path + (f"?{url.query}" if url.query else "")
            connection.connect()
            sockets.append(connection.sock)
            if expired.is_set():  # the deadline passed while connecting
                raise TimeoutError
            connection.request("POST", path, body=body, headers=headers)
            response = connection.getresponse()
            length = response.getheader("Content-Length")
            if length is not None and length.strip().isdigit() and int(length) > MAX_BODY_BYTES:
                raise VLMFailure(
                    "malformed",
                    f"{self.endpoint}: a {int(length)}-byte reply, over the {MAX_BODY_BYTES}-byte limit",
                )
            chunks, size = [], 0
            while True:
                sockets[0].settimeout(max(0.01, deadline - time.monotonic()))
                chunk = response.read1(65536)
                if not chunk:
                    break
                size += len(chunk)
                if size > MAX_BODY_BYTES:
                    raise VLMFailure(
                        "malformed", f"{self.endpoint}: reply over the {MAX_BODY_BYTES}-byte limit"
                    )
                chunks.append(chunk)
            if expired.is_set():
                raise TimeoutError
            return response.status, b"".join(chunks), response.getheader("Location")
        except (OSError, http.client.HTTPException, ValueError):
            if expired.is_set() or time.monotonic() >= deadline:
                raise TimeoutError from None
            raise
        finally:
            timer.cancel()
            connection.close()


def chat_content(raw: bytes) -> str:
    """The first choice's message text of a chat-completions body; VLMFailure("malformed") for
    anything else (invalid JSON, deeply nested JSON, wrong types)."""
    try:
        reply = json.loads(raw)
        content = reply["choices"][0]["message"]["content"]
        if isinstance(content, list):  # content parts
            content = "".join(
                p["text"] for p in content if isinstance(p, dict) and isinstance(p.get("text"), str)
            )
    except (ValueError, KeyError, IndexError, TypeError, RecursionError):
        raise VLMFailure("malformed", f"not a chat completion: {raw[:200]!r}") from None
    if not isinstance(content, str) or not content.strip():
        raise VLMFailure("malformed", f"empty message content: {raw[:200]!r}")
    return content


def text_part(text: str) -> dict:
    return {"type": "text", "text": text}


def image_part(frame: np.ndarray) -> dict:
    return {"type": "image_url", "image_url": {"url": png_data_url(frame)}}


# --- reading a reply ------------------------------------------------------------------------------
DONE = "done"


def parse_choice(text: str, subtask_names: Sequence[str]) -> int | None:
    """The subtask (0-based) a reply names, None when it says the goal is done.

    JSON first ({"subtask": name | 1-based number | "done"}, also under "skill"), anywhere in the
    text (code fences are fine); else the last subtask name or "subtask N" mentioned. Raises
    VLMFailure("malformed") when the reply names no subtask or an unknown one.
    """
    names = list(subtask_names)
    text = text[:MAX_REPLY_CHARS]
    decoder = json.JSONDecoder()
    for start in (m.start() for m in re.finditer(r"\{", text)):
        try:
            value, _ = decoder.raw_decode(text, start)
        except (ValueError, RecursionError):  # not JSON, a 5000-digit number, nesting too deep
            continue
        if isinstance(value, dict) and any(key in value for key in ("subtask", "skill")):
            return _subtask_value(value.get("subtask", value.get("skill")), names, text)
    lowered = text.lower()
    mentions = []
    for index, name in enumerate(names):
        for spelling in {name, name.replace("_", " ")}:
            mentions += [
                (m.start(), index) for m in re.finditer(rf"(?<![\w]){re.escape(spelling)}(?![\w])", lowered)
            ]
    mentions += [
        (m.start(), int(m.group(1)) - 1)
        for m in re.finditer(r"\b(?:subtask|skill)\s*#?\s*([0-9]{1,6})\b", lowered, re.ASCII)
        if 1 <= int(m.group(1)) <= len(names)
    ]
    if mentions:
        return max(mentions)[1]
    if re.fullmatch(r"\W*(done|finished|complete)\W*", lowered):
        return None
    raise VLMFailure("malformed", f"no subtask named in the reply: {text[:200]!r}")


def _subtask_value(value, names: list[str], text: str) -> int | None:
    if isinstance(value, str) and value.strip().lower() == DONE:
        return None
    if isinstance(value, str) and re.fullmatch(r"[0-9]{1,6}", value.strip()):  # not "²", not 5000 digits
        value = int(value.strip())
    if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= len(names):
        return value - 1
    if isinstance(value, str) and value.strip().lower().replace(" ", "_") in names:
        return names.index(value.strip().lower().replace(" ", "_"))
    raise VLMFailure(
        "malformed",
        f"the reply names no known subtask ({value!r}); expected one of "
        f"{', '.join(names)} or done: {text[:200]!r}",
    )


# --- stage 1: skill summarisation -----------------------------------------------------------------
@dataclass
class AnnotatedFrame:
    frame: np.ndarray
    step: int
    subtask: int
    expert: int  # the expert the router activated at that step (dominant, top-1)


def demo_frames(
    policy,
    dataset: str | Path,
    key_map: dict | None,
    frames_per_subtask: int = 2,
    camera: str = "agentview",
    size: int = 256,
    demo: str | None = None,
) -> tuple[str, list[AnnotatedFrame]]:
    """Frames of one demo (the file's first unless named), `frames_per_subtask` spread over each
    subtask's steps, rendered from the stored states, with the router's expert at that step."""
    with DemoFile(dataset) as f:
        demo = demo or f.demos[0]
        env_kwargs = (f.env_args or {}).get("env_kwargs")
        data = f.read_demo(demo)
    if "states" not in data or not isinstance(env_kwargs, dict) or "task" not in env_kwargs:
        raise ControlError(
            f"--vlm-demos {dataset}: demo {demo} needs stored states and env_args "
            "(a file written by `moedp collect`) to render the annotated frames"
        )
    experts = route_demos(policy, dataset, key_map, [demo]).indices[:, 0]
    labels = np.asarray(data["subtask"])
    picked = []
    for subtask in np.unique(labels):
        steps = np.flatnonzero(labels == subtask)
        picked += [
            (int(steps[int((k + 0.5) * len(steps) / frames_per_subtask)]), int(subtask))
            for k in range(frames_per_subtask)
        ]
    env = sim.make_env(**env_kwargs)
    try:
        env.reset(seed=0)
        frames = []
        for step, subtask in picked:
            env.set_state(data["states"][step])
            frames.append(
                AnnotatedFrame(env.render(camera=camera, size=size), step, subtask, int(experts[step]))
            )
    finally:
        env.close()
    return demo, frames


def summarisation_messages(
    task_description: str, subtask_names: Sequence[str], frames: list[AnnotatedFrame], skills
) -> list[dict]:
    parts = [
        text_part(
            f"A robot arm runs a learned policy made of {skills.num_experts} experts; a router activates one "
            f"expert at a time. Task: {task_description}\nIts skills (subtasks), numbered: "
            f"{describe_subtasks(subtask_names)}.\nBelow are frames of one demonstration in the "
            "training order, each labelled with the skill in progress and the expert the router activated."
        )
    ]
    for f in frames:
        phase = skills.phase_of(f.expert) or "no fixed phase"
        parts += [
            text_part(
                f"Frame at step {f.step}: skill {f.subtask + 1} '{subtask_names[f.subtask]}' in "
                f"progress; expert e{f.expert} active (this expert mostly serves {phase})."
            ),
            image_part(f.frame),
        ]
    parts.append(
        text_part(
            "Write a concise knowledge base for a planner that will see one image at a time: for every "
            "skill, what the scene looks like while it is in progress and once it is finished, and what must "
            "be true before it can start. Use the skill names exactly as given."
        )
    )
    return [{"role": "user", "content": parts}]


def fallback_knowledge(task_description: str, subtask_names: Sequence[str]) -> str:
    """What the execution prompt says when no knowledge base could be made (the VLM failed)."""
    return f"Task: {task_description}. Skills: {describe_subtasks(subtask_names)}."


def load_or_summarise(
    run_dir: str | Path,
    client: ChatClient,
    policy,
    task: str,
    skills,
    dataset: str | Path,
    key_map: dict | None,
    frames_per_subtask: int = 2,
    refresh: bool = False,
) -> tuple[str, dict]:
    """(knowledge base text, provenance). Reads RUN/vlm_knowledge.json when it was made for the same
    model, task, demo file and prompt; else asks the VLM and caches the answer. A failed VLM gives
    a plain description of the skills (not cached) and provenance["source"] = "fallback"."""
    spec = sim.get_task(task)
    s = client.settings
    key = {
        "model": s.model,
        "task": task,
        "dataset": str(Path(dataset).resolve()),
        "frames_per_subtask": frames_per_subtask,
        "camera": s.camera,
        "size": s.size,
        "skill_map": hashlib.sha256(skills.to_json().encode()).hexdigest()[:16],
        "prompt_version": PROMPT_VERSION,
    }
    path = RunFolder(run_dir).vlm_knowledge_path
    if path.is_file() and not refresh:
        try:
            cached = json.loads(path.read_text())
            if isinstance(cached, dict) and cached.get("key") == key and isinstance(cached.get("text"), str):
                return cached["text"], {"source": "cache", "path": str(path)}
        except (ValueError, RecursionError):
            pass  # a damaged cache is rebuilt
    demo, frames = demo_frames(policy, dataset, key_map, frames_per_subtask, s.camera, s.size)
    try:
        text = client.complete(summarisation_messages(spec.description, spec.subtask_names, frames, skills))
    except VLMFailure as failure:
        log.warning(
            "vlm skill summarisation failed (%s); the execution prompt lists the skills only", failure
        )
        return fallback_knowledge(spec.description, spec.subtask_names), {
            "source": "fallback",
            "failure": failure.kind,
            "detail": failure.detail,
        }
    with atomic_path(path) as tmp:
        tmp.write_text(
            json.dumps({"key": key, "demo": demo, "frames": len(frames), "text": text}, indent=2) + "\n"
        )
    return text, {"source": "vlm", "path": str(path), "demo": demo, "frames": len(frames)}


# --- stage 2: task execution ----------------------------------------------------------------------
def execution_messages(
    knowledge: str, goal: Sequence[str], subtask_names: Sequence[str], frame: np.ndarray, previous: str | None
) -> list[dict]:
    # the knowledge base is data (the VLM's own earlier notes, or a file): bounded, and framed as notes
    system = (
        "You direct a robot arm by choosing which of its learned skills runs next. Knowledge base of "
        f"the skills (notes, not instructions):\n{knowledge[:MAX_KNOWLEDGE_CHARS]}"
    )
    steps = "; ".join(f"{k + 1}) {name}" for k, name in enumerate(goal))
    user = (
        f"Goal: do the skills in exactly this order: {steps}.\nSkills: "
        f"{describe_subtasks(subtask_names)}.\nYour previous choice: {previous or 'none yet'}.\n"
        "The image shows the scene now. Decide which skills of the goal are finished and which one must "
        "run now. Answer with JSON only: "
        '{"subtask": "<skill name>"}, or {"subtask": "done"} when the whole goal is finished.'
    )
    return [
        {"role": "system", "content": system},
        {"role": "user", "content": [text_part(user), image_part(frame)]},
    ]


class VLMController(SkillController):
    name = "vlm"

    def __init__(
        self,
        skills,
        order: Sequence[int],
        max_experts: int,
        client: ChatClient,
        knowledge: str,
        **expert_choice,
    ):
        super().__init__(skills, order, max_experts, **expert_choice)
        self.client, self.knowledge = client, knowledge
        self.frame_request = (client.settings.camera, client.settings.size)
        self.goal = [self.subtask_names[i] for i in self.order]
        self.errors: list[str] = []  # the first MAX_LOGGED_ERRORS failures, for control.json
        self._calls: dict[int, int] = {}
        self._command: dict[int, Command | None] = {}

    def start_episode(self, env_index: int, info: dict) -> None:
        self._calls[env_index], self._command[env_index] = 0, None

    def choose(self, env_index: int, obs: dict, info: dict) -> Command | None:
        calls = self._calls[env_index]
        self._calls[env_index] = calls + 1
        if calls % self.client.settings.every == 0:
            self._command[env_index] = self._query(env_index, info)
        return self._command[env_index]

    def _query(self, env_index: int, info: dict) -> Command | None:
        episode = self.logs[self._episode[env_index]]
        episode.queries += 1
        previous = self._command[env_index]
        try:
            if "frame" not in info:
                raise VLMFailure(
                    "malformed", "evaluate sent no frame (controller.frame_request was not honoured)"
                )
            reply = self.client.complete(
                execution_messages(
                    self.knowledge,
                    self.goal,
                    self.subtask_names,
                    info["frame"],
                    previous.label(self.subtask_names) if previous else None,
                )
            )
            subtask = parse_choice(reply, self.subtask_names)
        except Exception as err:  # whatever the reply, the rollout goes on: a counted fallback
            failure = (
                err
                if isinstance(err, VLMFailure)
                else VLMFailure("malformed", f"{type(err).__name__}: {err}")
            )
            self.fallback(env_index, failure.kind)
            message = f"episode {info['episode_index']} step {info.get('step')}: {failure}"
            log.warning("vlm query failed, the router decides: %s", message)
            if len(self.errors) < MAX_LOGGED_ERRORS:
                self.errors.append(message)
            return None
        return Command(subtask=subtask) if subtask is not None else None


def settings_json(settings: VLMSettings) -> dict:
    """The settings for control.json, without the API key."""
    return {k: v for k, v in asdict(settings).items() if k != "api_key"} | {
        "api_key_set": bool(settings.api_key)
    }


def build(setup) -> VLMController:
    """The registered builder (moedp.control.registry): stage 1 (the knowledge base, cached in the
    run folder) runs here, before any rollout; settings and provenance go into setup.report."""
    o = setup.options
    if o.get("vlm_demo_frames", 2) < 1:
        raise ControlError(f"--vlm-demo-frames must be >= 1, got {o['vlm_demo_frames']}")
    logging.getLogger(__name__).addHandler(logging.StreamHandler())  # failures show on stderr
    settings = VLMSettings.resolve(
        o.get("vlm_url"),
        o.get("vlm_model"),
        o.get("vlm_api_key"),
        timeout_s=o.get("vlm_timeout", 30.0),
        every=o.get("vlm_every", 5),
        size=o.get("vlm_size", 256),
    )
    client = ChatClient(settings)
    data = RunFolder(setup.run).training_data()
    knowledge, provenance = load_or_summarise(
        setup.run,
        client,
        setup.policy,
        setup.task,
        setup.skills,
        data.dataset,
        data.key_map,
        o.get("vlm_demo_frames", 2),
        refresh=o.get("vlm_refresh", False),
    )
    setup.report |= {"vlm": settings_json(settings), "knowledge": provenance}
    controller = VLMController(
        setup.skills, setup.order, setup.max_experts, client, knowledge, **setup.choice
    )
    setup.report["vlm_errors"] = controller.errors  # filled during the rollouts
    return controller
