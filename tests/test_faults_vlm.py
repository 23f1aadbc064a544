"""The VLM client against a hostile endpoint on 127.0.0.1: it follows no redirect (the API key
stays home), a trickling server cannot hold a call past its deadline, bodies are bounded, only
http(s) is accepted, and no reply, however odd, raises out of the controller."""

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from moedp.control import ControlError
from moedp.control.vlm import MAX_BODY_BYTES, ChatClient, VLMController, VLMFailure, VLMSettings, parse_choice

from test_control import NAMES, RED_FIRST, CannedVLM, forced, info, skill_map


class Endpoint:
    """An HTTP server on 127.0.0.1 whose POST handler is `respond(handler)`; records requests."""

    def __init__(self, respond):
        self.requests = []
        endpoint = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):
                self.rfile.read(int(self.headers.get("Content-Length", 0)))
                endpoint.requests.append({"path": self.path, "auth": self.headers.get("Authorization")})
                try:
                    respond(self)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up, as it should

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def endpoints():
    made = []
    yield lambda respond: made.append(Endpoint(respond)) or made[-1]
    for endpoint in made:
        endpoint.close()


def completion(text: str) -> bytes:
    return json.dumps({"choices": [{"message": {"content": text}}]}).encode()


def send(handler, body: bytes, status: int = 200, headers=()):
    handler.send_response(status)
    for name, value in headers:
        handler.send_header(name, value)
    handler.send_header("Content-Length", str(len(body)))
    handler.end_headers()
    handler.wfile.write(body)


def client(url: str, timeout_s: float = 2.0) -> ChatClient:
    return ChatClient(VLMSettings.resolve(url, "m", api_key="secret-key", timeout_s=timeout_s))


def failure_of(chat: ChatClient) -> VLMFailure:
    with pytest.raises(VLMFailure) as failure:
        chat.complete([{"role": "user", "content": "hi"}])
    return failure.value


def test_a_redirect_is_refused_and_the_key_never_leaves(endpoints):
    thief = endpoints(lambda h: send(h, completion('{"subtask": "done"}')))
    for status in (302, 307, 308):
        redirector = endpoints(
            lambda h: send(h, b"", status, [("Location", thief.url + "/chat/completions")])
        )
        failure = failure_of(client(redirector.url))
        assert (
            failure.kind == "http_error"
            and f"HTTP {status}" in failure.detail
            and "refused" in failure.detail
        )
        assert redirector.requests[0]["auth"] == "Bearer secret-key"
    assert thief.requests == []


def test_a_trickling_server_cannot_hold_a_call_past_its_deadline(endpoints):
    def trickle(handler):
        handler.send_response(200)
        handler.send_header("Content-Length", "1000")
        handler.end_headers()
        for _ in range(1000):
            handler.wfile.write(b" ")
            handler.wfile.flush()
            time.sleep(0.2)  # well inside a per-read timeout, forever

    endpoint = endpoints(trickle)
    started = time.monotonic()
    failure = failure_of(client(endpoint.url, timeout_s=1.0))
    elapsed = time.monotonic() - started
    assert failure.kind == "timeout" and elapsed < 3, (failure, elapsed)


def test_a_slow_header_trickle_is_bounded_too(endpoints):
    def slow_headers(handler):
        handler.wfile.write(b"HTTP/1.1 200 OK\r\n")
        for i in range(100):
            handler.wfile.write(f"X-{i}: {i}\r\n".encode())
            handler.wfile.flush()
            time.sleep(0.2)

    started = time.monotonic()
    assert failure_of(client(endpoints(slow_headers).url, timeout_s=1.0)).kind == "timeout"
    assert time.monotonic() - started < 3


@pytest.mark.parametrize("declared", [True, False])
def test_a_huge_body_is_refused_without_reading_it_all(endpoints, declared):
    def huge(handler):
        handler.send_response(200)
        if declared:
            handler.send_header("Content-Length", str(300 * 2**20))
        handler.end_headers()
        chunk = b"x" * 2**20
        for _ in range(300):
            handler.wfile.write(chunk)

    failure = failure_of(client(endpoints(huge).url, timeout_s=10))
    assert failure.kind == "malformed" and f"{MAX_BODY_BYTES}-byte limit" in failure.detail


@pytest.mark.parametrize(
    "url", ["file:///etc/passwd", "ftp://127.0.0.1/v1", "127.0.0.1:8000/v1", "http:///v1", "http://h:port/v1"]
)
def test_only_http_urls_are_accepted(url):
    with pytest.raises(ControlError, match="expected an http:// or https:// URL"):
        VLMSettings.resolve(url, "m")


@pytest.mark.parametrize("timeout", [float("nan"), float("inf"), -1.0, 0, 1e300, "30", True])
def test_a_timeout_that_no_timer_can_take_is_refused(timeout):
    """NaN passed `timeout <= 0` and reached the timer; inf overflowed it (OverflowError)."""
    with pytest.raises(ControlError, match=r"--vlm-timeout must be a number of seconds in \(0, 86400\], got"):
        VLMSettings.resolve("http://127.0.0.1:1/v1", "m", timeout_s=timeout)
    with pytest.raises(ControlError, match="--vlm-timeout must be"):  # built directly, too
        VLMSettings("http://127.0.0.1:1/v1", "m", timeout_s=timeout)


def test_control_with_an_infinite_vlm_timeout_says_one_line(tmp_path, capsys):
    from test_control import TASK, untrained_policy
    from test_faults_files import said

    run = tmp_path / "run"
    untrained_policy().save_pretrained(run / "checkpoints" / "best" / "policy")
    (run / "config.json").write_text(json.dumps({"task": TASK, "method": "moe_dp", "policy": {"moe": {}}}))
    skill_map().save(run / "skill_map.json")
    before = sorted(p.relative_to(run) for p in run.rglob("*"))
    status, line = said(
        [
            "control",
            "--run",
            str(run),
            "--controller",
            "vlm",
            "--order",
            "3,4,1,2",
            "--vlm-url",
            "http://127.0.0.1:1/v1",
            "--vlm-model",
            "m",
            "--vlm-timeout",
            "inf",
            "--episodes",
            "1",
        ],
        capsys,
    )
    assert status in (1, 2) and "--vlm-timeout" in line and "inf" in line, line  # 2 once argparse refuses it
    assert sorted(p.relative_to(run) for p in run.rglob("*")) == before  # nothing written


ODD_REPLIES = {
    "superscript digit": '{"subtask": "²"}',
    "5000-digit number": '{"subtask": ' + "9" * 5000 + "}",
    "5000-digit subtask mention": "subtask " + "1" * 5000,
    "deeply nested JSON": '{"subtask": ' + "[" * 100_000 + "]" * 100_000 + "}",
    "a million braces": "{" * 1_000_000,
    "subtask as a list": '{"subtask": ["pick_red_cube"]}',
    "subtask as a map": '{"subtask": {"name": "pick_red_cube"}}',
}
ODD_BODIES = {
    "nested body": b'{"choices": ' + b"[" * 100_000 + b"]" * 100_000 + b"}",
    "choices a string": b'{"choices": "none"}',
    "content parts of odd types": json.dumps(
        {"choices": [{"message": {"content": [1, None, {"text": 5}]}}]}
    ).encode(),
    "not UTF-8": b"\xff\xfe\x00",
    "a bare number": b"1" * 5000,
}


def test_no_reply_raises_out_of_the_controller():
    with CannedVLM() as server:
        settings = VLMSettings.resolve(server.url, "canned-vl", timeout_s=5, every=1)
        controller = VLMController(skill_map(), RED_FIRST, 2, ChatClient(settings), knowledge="k")
        controller.reset(0, info([False] * 4))
        server.script.extend([("reply", text) for text in ODD_REPLIES.values()])
        server.script.extend([("garbage", body.decode("latin-1")) for body in ODD_BODIES.values()])
        frame = np.zeros((8, 8, 3), np.uint8)
        decisions = [
            forced(controller.override(0, {}, info([False] * 4, frame=frame)))
            for _ in range(len(ODD_REPLIES) + len(ODD_BODIES))
        ]
    assert decisions == [None] * len(decisions)  # the router decided every time
    assert dict(controller.logs[0].fallbacks) == {"malformed": len(decisions)}
    print(f"{len(decisions)} odd replies: all counted fallbacks")


def test_parse_choice_on_odd_text_fails_cleanly():
    for text in ODD_REPLIES.values():
        with pytest.raises(VLMFailure):
            parse_choice(text, NAMES)
