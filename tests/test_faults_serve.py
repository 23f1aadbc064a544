"""`moedp serve` against hostile input, over real loopback sockets: no non-finite value reaches a
robot, an unauthenticated client cannot make the server decode its payload, limits hold, and the
server keeps serving throughout (a bounded fuzz run at the end)."""

import argparse
import re
import time

import msgpack
import numpy as np
import pytest
import torch
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from moedp.commands.serve import resolve_token
from moedp.policy import NonFiniteError, RouterOverride
from moedp.serve.client import PolicyClient, PolicyServerError
from moedp.serve.protocol import MAX_OBJECTS, TOKEN_ENV, ProtocolError, pack, request, unpack
from moedp.serve.server import PolicyServer, PolicyService

from test_serve import LOWDIM, in_process, observation, tiny_policy


@pytest.fixture(scope="module")
def policy():
    return tiny_policy()


@pytest.fixture
def server(policy):
    with PolicyServer(PolicyService(policy), port=0) as srv:
        yield srv


def exchange(ws, payload) -> dict:
    ws.send(payload)
    return unpack(ws.recv(timeout=10))


BAD_VALUES = {"nan": np.nan, "inf": np.inf, "-inf": -np.inf, "huge": 1e38}


@pytest.mark.parametrize("bad", sorted(BAD_VALUES))
def test_non_finite_observation_is_refused_before_it_enters_the_history(server, policy, bad):
    spoiled = {**observation(1), "object": np.array([0.0, BAD_VALUES[bad], 0.0, 0.0], np.float32)}
    with PolicyClient(server.url) as client:
        client.act(observation(0), seed=0)
        with pytest.raises(
            PolicyServerError, match=r"bad_request: observation 'object': 1 value\(s\) NaN, inf"
        ):
            client.act(spoiled, seed=1)
        # the next good step conditions on [step 0, step 2]: the refused one left no trace
        result = client.act(observation(2), seed=2)
    expected = in_process(policy, [observation(0), observation(2)], seed=2).action[0].numpy()
    assert np.isfinite(result.action).all() and result.step == 2
    np.testing.assert_array_equal(result.action, expected)


def test_non_finite_observation_sent_as_a_list_is_refused(server):
    with connect(server.url) as ws:
        answer = exchange(
            ws,
            pack(
                request(
                    "act", {"observation": {"robot0_eef_pos": [0.0, float("nan"), 0.0], "object": [0.0] * 4}}
                )
            ),
        )
        assert answer["error"]["type"] == "bad_request" and "'robot0_eef_pos'" in answer["error"]["message"]
        answer = exchange(
            ws,
            pack(
                request(
                    "act",
                    {"observation": {"robot0_eef_pos": [0.0, 1e300, 0.0], "object": ["a", "b", None, {}]}},
                )
            ),
        )
        assert answer["error"]["type"] == "bad_request", answer


@pytest.mark.parametrize("weight", [float("inf"), float("nan"), -1.0])
def test_override_weight_must_be_finite(server, weight):
    with PolicyClient(server.url) as client:
        with pytest.raises(PolicyServerError, match="bad_request: override: .*finite and non-negative"):
            client.override(experts={0: weight, 1: 1.0})
        assert not client.act(observation(0), seed=0).routing["overridden"]  # nothing was set
    with pytest.raises(ValueError, match="finite"):
        RouterOverride.experts({0: float("inf")}, 4)


def test_a_policy_with_nan_weights_never_sends_an_action(policy):
    broken = tiny_policy()
    with torch.no_grad():
        next(broken.denoiser.parameters()).fill_(float("nan"))
    with PolicyServer(PolicyService(broken), port=0) as srv, PolicyClient(srv.url) as client:
        with pytest.raises(PolicyServerError, match=r"policy_error: .*predicted 'action'.*NaN"):
            client.act(observation(0), seed=0)
    history = {k: torch.from_numpy(np.stack([observation(0)[k]] * 2))[None] for k in LOWDIM}
    with pytest.raises(NonFiniteError, match="predicted 'action'"):
        broken.predict_action(history)
    # in-process, a non-finite observation is refused before any computation
    history["object"][0, 1, 2] = float("inf")
    with pytest.raises(NonFiniteError, match="observation 'object'"):
        policy.predict_action(history)


def tiny_maps_message(count: int) -> bytes:
    """The attack of the issue: one message of many tiny array maps (a Python hook each to decode)."""
    tiny = {"dtype": "uint8", "shape": [1], "bytes": b"\x00"}
    return msgpack.packb({"id": 9, "method": "act", "params": {"observation": {"object": [tiny] * count}}})


def test_the_token_is_checked_before_any_message_is_read(policy):
    from websockets.exceptions import InvalidStatus

    with PolicyServer(PolicyService(policy), port=0, token="s3cret", max_message_bytes=16 * 2**20) as srv:
        for headers in (None, {"Authorization": "Bearer wrong"}, {"Authorization": "s3cret"}):
            with pytest.raises(InvalidStatus) as refused:
                connect(srv.url, additional_headers=headers)  # no connection: nothing can be sent
            assert refused.value.response.status_code == 401
        with PolicyClient(srv.url, token="s3cret") as client:
            assert client.act(observation(0), seed=0).action.shape == (8, 7)
    with pytest.raises(ValueError, match="printable"):
        PolicyServer(PolicyService(policy), token=" padded")


def short_strings_message(megabytes: float = 7.9) -> bytes:
    """Issue 45's expensive message inside the old limits: 42 lists of 65536 one-letter strings
    (2.75 M strings, ~400 ms to decode with the GIL held)."""
    lists = int(megabytes * 2**20 / (2 * 65536))
    return msgpack.packb(
        {"id": 9, "method": "act", "params": {"observation": {f"k{i}": ["a"] * 65536 for i in range(lists)}}}
    )


def fixarrays_message(count: int) -> bytes:
    """Values in many 15-entry arrays: no header gives the count away, the walk must count them."""
    return msgpack.packb({"id": 9, "method": "act", "params": {"observation": {"x": [["a"] * 15] * count}}})


SHAPES_REFUSED = {
    "too many maps": (tiny_maps_message(MAX_OBJECTS), f"at most {MAX_OBJECTS} values"),
    "2.75 M short strings": (short_strings_message(), f"at most {MAX_OBJECTS} values"),
    "many small arrays": (fixarrays_message(MAX_OBJECTS // 16 + 1), f"at most {MAX_OBJECTS} values"),
    "a 70000-entry list": (
        msgpack.packb({"id": 1, "method": "info", "params": [[]] * 70_000}),
        f"at most {MAX_OBJECTS} values",
    ),
    "nested 9 deep": (
        msgpack.packb({"id": 1, "method": "info", "params": [[[[[[[[1]]]]]]]]}),
        "nest at most 8 deep",
    ),
    "a 2 KB string": (msgpack.packb({"id": 1, "method": "x" * 2048}), "at most 1024 bytes"),
    "an ext value": (
        msgpack.packb({"id": msgpack.ExtType(5, b"x"), "method": "info"}),
        "ext values are not accepted",
    ),
    "a float map key": (
        msgpack.packb({"id": 1, "method": "info", "params": {1.5: 1}}),
        "map keys must be strings",
    ),
    "bytes after the map": (pack(request("info")) + b"\xc0", "1 bytes after the message's map"),
    "a truncated map": (pack(request("info"))[:-2], "ends inside a value"),
    "a list header past the end": (b"\x81\xa6method\xdd\x00\x00\x10\x00", "ends inside a value"),
}


@pytest.mark.parametrize("case", sorted(SHAPES_REFUSED))
def test_message_shapes_no_client_sends_are_refused_before_decoding(server, case):
    data, message = SHAPES_REFUSED[case]
    started = time.perf_counter()
    with pytest.raises(ProtocolError, match=re.escape(message)):
        unpack(data)
    # generous: a walk of at most MAX_OBJECTS headers is ~2 ms; decoding the 2.75 M strings took ~400
    assert time.perf_counter() - started < 0.1, case
    with connect(server.url, max_size=None) as ws:
        answer = exchange(ws, data)
        assert answer["error"]["type"] == "bad_request" and message in answer["error"]["message"], answer
        assert exchange(ws, pack(request("info", request_id=2)))["ok"]  # the connection stays usable


def test_the_largest_shapes_within_the_limits_decode():
    """What a client may send: a low-dim key as a long list, a request 8 deep, long names."""
    long_list = [0.5] * (MAX_OBJECTS - 16)
    decoded = unpack(msgpack.packb({"id": 1, "method": "act", "params": {"observation": {"x": long_list}}}))
    assert decoded["params"]["observation"]["x"] == long_list
    deep = {"id": 1, "method": "info", "params": {"a": [[[[[[1]]]]]]}}  # 8 maps and arrays inside each other
    assert unpack(msgpack.packb(deep)) == deep
    named = {"id": "x" * 1024, "method": "info", "params": {"y" * 1024: b"\x00" * 2**20, 7: None, -3: True}}
    assert unpack(msgpack.packb(named)) == named


@pytest.mark.parametrize("token", ["pässwörd-秘密", "plain ascii"])
def test_any_utf8_token(policy, token):
    with PolicyServer(PolicyService(policy), port=0, token=token) as srv:
        with PolicyClient(srv.url, token=token) as client:
            assert client.act(observation(0), seed=0).action.shape == (8, 7)
        for wrong in ("wrong", "pässwörd", token + "x"):
            with pytest.raises(PolicyServerError, match="unauthorized: HTTP 401"):
                PolicyClient(srv.url, token=wrong)


def test_idle_connections_are_closed(policy):
    with PolicyServer(PolicyService(policy), port=0, idle_timeout_s=0.5) as srv:
        with connect(srv.url) as ws:
            assert exchange(ws, pack(request("info")))["ok"]  # activity resets the clock
            with pytest.raises(ConnectionClosed) as closed:
                ws.recv(timeout=5)
            assert closed.value.rcvd.code == 1000 and "idle" in closed.value.rcvd.reason
        with connect(srv.url) as ws:  # one that never sends is closed too
            with pytest.raises(ConnectionClosed):
                ws.recv(timeout=5)


def test_connections_beyond_the_cap_are_refused(policy):
    with PolicyServer(PolicyService(policy), port=0, max_connections=2) as srv:
        first, second = PolicyClient(srv.url), PolicyClient(srv.url)
        with pytest.raises(PolicyServerError, match="refused: HTTP 503.*2 connections already open"):
            PolicyClient(srv.url)
        first.close()
        time.sleep(0.2)  # the server notices the close
        with PolicyClient(srv.url) as third:
            assert third.act(observation(0), seed=0).action.shape == (8, 7)
        assert second.info()["action_dim"] == 7
        second.close()
    with pytest.raises(ValueError, match="max_connections must be > 0"):
        PolicyServer(PolicyService(tiny_policy()), max_connections=0)


def test_token_from_a_file_or_the_environment(tmp_path, monkeypatch):
    def args(token=None, token_file=None):
        return argparse.Namespace(token=token, token_file=token_file)

    monkeypatch.delenv(TOKEN_ENV, raising=False)
    assert resolve_token(args()) is None
    path = tmp_path / "token"
    path.write_text("gëheim token\nsecond line\n", encoding="utf-8")
    assert resolve_token(args(token_file=path)) == "gëheim token"
    monkeypatch.setenv(TOKEN_ENV, "from-env")
    assert resolve_token(args()) == "from-env"
    assert resolve_token(args(token="flag")) == "flag"
    path.write_bytes(b"\xff\xfe")
    with pytest.raises(SystemExit, match=f"--token-file {path}: cannot read a UTF-8 token"):
        resolve_token(args(token_file=path))
    path.write_text("\n")
    with pytest.raises(SystemExit, match="is empty"):
        resolve_token(args(token_file=path))
    with pytest.raises(SystemExit, match="not both"):
        resolve_token(args(token="a", token_file=path))


def fuzz_messages(rng: np.random.Generator, count: int) -> list[bytes]:
    """Valid requests with flipped bytes, truncations and splices, plus random msgpack values."""
    valid = [pack(request("act", {"observation": observation(i), "seed": i}, i)) for i in range(4)]
    valid += [
        pack(request("override", {"experts": {1: 0.5, 2: 0.5}})),
        pack(request("info")),
        pack(request("reset")),
    ]
    out = []
    for i in range(count):
        data = bytearray(valid[i % len(valid)])
        kind = i % 4
        if kind == 0:
            for _ in range(rng.integers(1, 4)):
                data[rng.integers(len(data))] = rng.integers(256)
        elif kind == 1:
            data = data[: rng.integers(len(data))]
        elif kind == 2:
            cut = rng.integers(len(data))
            data = data[:cut] + valid[(i + 1) % len(valid)][cut:]
        else:
            data = bytearray(
                msgpack.packb(
                    {
                        "id": i,
                        "method": "act",
                        "params": {
                            "observation": {
                                k: [
                                    float(x)
                                    for x in rng.choice([0.0, np.nan, np.inf, 1e300, -1e-300, 7.0], size=d)
                                ]
                                for k, d in LOWDIM.items()
                            }
                        },
                    }
                )
            )
        out.append(bytes(data))
    return out


def test_fuzz_the_server_stays_up_and_never_sends_a_non_finite_action(server):
    messages = fuzz_messages(np.random.default_rng(0), 400)
    kinds: dict[str, int] = {}
    with connect(server.url) as ws:
        for data in messages:
            try:
                answer = exchange(ws, data)
            except ConnectionClosed:  # a frame the WebSocket layer refuses: reconnect
                ws = connect(server.url)
                kinds["closed"] = kinds.get("closed", 0) + 1
                continue
            kind = "ok" if answer.get("ok") else answer["error"]["type"]
            kinds[kind] = kinds.get(kind, 0) + 1
            if answer.get("ok") and "action" in answer["result"]:
                assert np.isfinite(answer["result"]["action"]).all()
        ws.close()
    print(f"fuzz: {len(messages)} bad inputs, replies {kinds}")
    assert "internal_error" not in kinds
    with PolicyClient(server.url) as client:  # up throughout
        assert client.act(observation(0), seed=0).action.shape == (8, 7)


def test_every_param_given_every_kind_of_value_gets_a_clear_refusal(policy):
    from moedp.skills.skill_map import skill_map_from_counts

    values = [
        None,
        True,
        -1,
        2**64 - 1,
        1.5,
        float("nan"),
        "x",
        "²",
        b"\x00",
        [],
        [1, "a"],
        {},
        {"a": 1},
        {1: 2.0},
        {"dtype": "float32", "shape": [0], "bytes": b""},
        np.zeros(3, np.float32),
        np.zeros((2, 2), np.uint8),
    ]
    skills = skill_map_from_counts(np.array([[0, 0], [0, 6], [10, 0], [0, 4]]), ["reach", "grasp"])
    tried, kinds = 0, set()
    with PolicyServer(PolicyService(policy, skills), port=0) as srv, connect(srv.url) as ws:
        for method in ("info", "reset", "act", "override", None, 3):
            for key in ("observation", "seed", "experts", "skill", "none"):
                for value in values:
                    params = {key: value, **({"observation": observation(0)} if key == "seed" else {})}
                    answer = exchange(ws, pack({"id": tried, "method": method, "params": params}))
                    tried += 1
                    assert answer["ok"] or answer["error"]["type"] in ("bad_request", "policy_error"), (
                        params,
                        answer,
                    )
                    kinds.add("ok" if answer["ok"] else answer["error"]["type"])
        for params in (None, 1, "x", [], [1]):
            answer = exchange(ws, pack({"id": 1, "method": "info", "params": params}))
            assert answer["ok"] is False and answer["error"]["type"] == "bad_request", answer
    print(f"{tried} requests of every method x param x type: replies {sorted(kinds)}")


@pytest.mark.parametrize(
    "experts",
    [
        {0: 1e308, 1: 1.0},
        {0: 1e7},
        {0: True},
        {0: "1"},
        [True],
        [False, 1],
        {True: 1.0},
        [1, 1],
        [],
        {},
        [1.0],
        ["0"],
        [2**64 - 1],
    ],
)
def test_override_edge_cases_are_bad_requests(server, experts):
    with PolicyClient(server.url) as client:
        with pytest.raises(PolicyServerError) as refused:
            client.override(experts=experts)
        assert refused.value.kind == "bad_request", refused.value
        said = str(refused.value)
        assert "override:" in said or "map keys must be strings or integers" in said, said
        assert not client.act(observation(0), seed=0).routing["overridden"]  # nothing was set
        assert client.override(experts={0: 1e6, 1: 0.0}) == {"experts": [0, 1], "weights": [1e6, 0.0]}


def raw_handshake(port: int, *headers: str) -> bytes:
    """An opening handshake written by hand (websockets' client would not send a header twice)."""
    import socket

    lines = [
        "GET / HTTP/1.1",
        f"Host: 127.0.0.1:{port}",
        "Upgrade: websocket",
        "Connection: Upgrade",
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
        "Sec-WebSocket-Version: 13",
        *headers,
    ]
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        return sock.recv(4096)


def test_duplicate_authorization_headers_get_400_and_no_traceback(policy, caplog):
    import logging

    caplog.set_level(logging.DEBUG, logger="websockets")
    with PolicyServer(PolicyService(policy), port=0, token="s3cret") as srv:
        assert raw_handshake(srv.port, "Authorization: Bearer s3cret").startswith(b"HTTP/1.1 101")
        caplog.clear()
        tries = 20
        for second in ("Bearer s3cret", "Bearer wrong", ""):
            for _ in range(tries):
                answer = raw_handshake(srv.port, "Authorization: Bearer s3cret", f"Authorization: {second}")
                assert answer.startswith(b"HTTP/1.1 400"), answer[:200]
                assert b"2 Authorization headers" in answer
        with PolicyClient(srv.url, token="s3cret") as client:  # still serving
            assert client.act(observation(0), seed=0).action.shape == (8, 7)
    refusals = [r for r in caplog.records if "rejected" in r.getMessage()]
    assert len(refusals) <= 3 * tries + 1
    assert all(r.exc_info is None and r.levelno < logging.WARNING for r in caplog.records), [
        (r.levelname, r.getMessage()) for r in caplog.records if r.exc_info or r.levelno >= logging.WARNING
    ]
    assert all(len(r.getMessage()) < 120 for r in refusals)
    # without a token the header means nothing: no refusal for it
    with PolicyServer(PolicyService(policy), port=0) as srv:
        assert raw_handshake(srv.port, "Authorization: a", "Authorization: b").startswith(b"HTTP/1.1 101")


def test_large_requests_past_the_total_budget_are_answered_busy(policy):
    """Requests held by all connections stay within max_buffered_bytes; small ones always fit."""
    import threading

    gate = threading.Event()
    padded = {**observation(0), "padding": np.zeros(600_000, np.uint8)}  # ~0.6 MiB, ignored by the policy
    with PolicyServer(
        PolicyService(policy), port=0, max_message_bytes=4 * 2**20, max_buffered_bytes=2**20
    ) as srv:
        srv.service.executor.submit(gate.wait, 30)  # the policy worker is busy: a request waits, held
        with connect(srv.url, max_size=None) as first, connect(srv.url) as small:
            first.send(pack(request("act", {"observation": padded, "seed": 0}, 1)))
            deadline = time.monotonic() + 10
            while srv.buffered_bytes == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert 600_000 < srv.buffered_bytes < 700_000
            with PolicyClient(srv.url, max_message_bytes=4 * 2**20) as second:
                with pytest.raises(PolicyServerError, match=r"busy: the server holds 0\.6 MiB .*is 1 MiB"):
                    second.act(padded, seed=0)
            small.send(pack(request("act", {"observation": observation(1), "seed": 1}, 2)))  # taken, waits
            gate.set()
            answers = [unpack(first.recv(timeout=10)), unpack(small.recv(timeout=10))]
            assert [a["ok"] for a in answers] == [True, True] and [a["id"] for a in answers] == [1, 2]
        assert srv.buffered_bytes == 0


def server_rss_mb(pid: int, field: str = "VmRSS") -> float:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    raise KeyError(field)


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    """A run folder as `moedp train` leaves it (config.json, checkpoints/latest/policy)."""
    import json

    run = tmp_path_factory.mktemp("run")
    tiny_policy().save_pretrained(run / "checkpoints" / "latest" / "policy")
    (run / "config.json").write_text(json.dumps({"method": "moe_dp", "task": None, "policy": {"moe": {}}}))
    return run


@pytest.mark.slow
def test_pipelined_large_requests_do_not_grow_the_server(run_folder):
    """Issue 45: 8 connections send 30 act requests of ~8 MiB each without reading a reply (before:
    +1.36 GB, kept after they closed). A real `moedp serve` process; its RSS from /proc."""
    import os
    import subprocess
    import sys
    import threading

    # 20 denoising steps: predictions slower than the clients send, so that requests pile up
    # wherever the server lets them (before: 16 per connection in websockets' queue, +1.1 GB here)
    argv = [
        "serve",
        "--run",
        str(run_folder),
        "--port",
        "0",
        "--max-message-mb",
        "9",
        "--num-inference-steps",
        "20",
    ]
    process = subprocess.Popen(
        [sys.executable, "-m", "moedp", *argv],
        stdout=subprocess.PIPE,
        text=True,
        stderr=subprocess.STDOUT,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    try:
        for line in process.stdout:
            if line.startswith("listening on "):
                break
        url = line.split()[2].rstrip(";")
        with PolicyClient(url) as client:
            client.act(observation(0), seed=0)  # warm: the first prediction's allocations
        before = server_rss_mb(process.pid)
        # random bytes: nothing a compression layer could shrink
        padding = np.random.default_rng(0).integers(0, 256, 8 * 2**20 - 400, dtype=np.uint8)
        payload = pack(request("act", {"observation": {**observation(1), "padding": padding}, "seed": 1}))
        peak, done = [before], threading.Event()

        def sample() -> None:
            while not done.is_set():
                peak[0] = max(peak[0], server_rss_mb(process.pid))
                time.sleep(0.01)

        def pipeline(ws) -> None:
            for _ in range(30):
                ws.send(payload)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        connections = [connect(url, max_size=None, ping_interval=None, compression=None) for _ in range(8)]
        senders = [threading.Thread(target=pipeline, args=(ws,)) for ws in connections]
        for sender in senders:
            sender.start()
        for sender in senders:
            sender.join(300)
        assert not any(sender.is_alive() for sender in senders)
        for ws in connections:  # every request was answered (read now: a client that closes with replies
            replies = [unpack(ws.recv(timeout=60)) for _ in range(30)]  # unread waits out its close timeout)
            assert all(reply["ok"] for reply in replies), replies[0]
            ws.close()
        time.sleep(1.0)  # the server sees the closes and trims its heap
        done.set()
        sampler.join()
        after = server_rss_mb(process.pid)
        growth, kept = peak[0] - before, after - before
        print(
            f"server RSS {before:.0f} MB before, peak +{growth:.0f} MB, +{kept:.0f} MB after the clients "
            "closed"
        )
        assert growth < 300, f"peak RSS growth {growth:.0f} MB"
        assert kept < 64, f"{kept:.0f} MB kept after the clients closed"
        with PolicyClient(url) as client:  # still serving
            assert client.act(observation(2), seed=2).action.shape == (8, 7)
    finally:
        process.terminate()
        process.wait(10)


def folder_state(folder) -> dict:
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(folder.rglob("*"))}


def spoil_checkpoint(run, how: str) -> None:
    """Damage a copy of a run folder the way issue 45's cases do."""
    from moedp.policy.checkpoint import CONFIG_FILE, FORMAT, WEIGHTS_FILE, load_tensors, save_tensors

    policy_dir = run / "checkpoints" / "latest" / "policy"
    if how == "policy config.json nested 100k deep":
        (policy_dir / CONFIG_FILE).write_text("[" * 100_000 + "]" * 100_000)
    elif how == "run config.json nested 100k deep":
        (run / "config.json").write_text('{"a": ' * 100_000 + "1" + "}" * 100_000)
    else:
        tensors, metadata = load_tensors(policy_dir / WEIGHTS_FILE)
        metadata = (
            {"format": FORMAT}
            if how == "weights metadata without config"
            else {"format": FORMAT, "config": "{not json"}
        )
        save_tensors(policy_dir / WEIGHTS_FILE, tensors, metadata)


BAD_SERVE_ARGS = {  # argv after `moedp serve --run RUN` -> (exit code, what the line must name)
    "--max-message-mb inf": (2, "argument --max-message-mb: must be a finite number > 0, got inf"),
    "--max-message-mb nan": (2, "argument --max-message-mb: must be a finite number > 0, got nan"),
    "--max-message-mb 1e12": (2, "argument --max-message-mb: must be at most 1024"),
    "--idle-timeout-s inf": (2, "argument --idle-timeout-s: must be a finite number > 0"),
    "--port 70000": (2, "argument --port: must be in [0, 65535]"),
    "--port -1": (2, "argument --port: must be in [0, 65535]"),
    "--port http": (2, "argument --port: invalid int value: 'http'"),
    "--device nonsense": (2, "--device nonsense: not a torch device"),
    "--device meta": (2, "--device meta: the server runs on cpu, cuda or mps"),
    "--device cuda": (2, "--device cuda: no CUDA GPU is available here"),
    "--device cuda:7": (2, "--device cuda:7:"),
}
BAD_CHECKPOINTS = {  # how the run folder is spoiled -> (the file the line must name, what it must say)
    "policy config.json nested 100k deep": ("checkpoints/latest/policy/config.json: ", "nested too deeply"),
    "run config.json nested 100k deep": ("run/config.json: ", "nested too deeply"),
    "weights metadata without config": ("policy/model.safetensors: ", "no 'config'"),
    "weights metadata with non-JSON config": ("policy/model.safetensors: metadata 'config'", "JSON"),
}


@pytest.mark.parametrize("case", sorted(BAD_SERVE_ARGS) + sorted(BAD_CHECKPOINTS))
def test_every_bad_serve_input_gets_one_line_and_a_usage_or_failure_code(run_folder, tmp_path, capsys, case):
    """Issue 45, item 6 for `moedp serve`: one line naming what was wrong, exit 2 (usage) or 1
    (failure), no traceback, nothing written."""
    import shutil

    from moedp.cli import main as moedp

    if case.startswith("--device cuda") and torch.cuda.is_available() and case == "--device cuda":
        pytest.skip("this machine has a GPU: --device cuda is valid here")
    run = tmp_path / "run"
    shutil.copytree(run_folder, run)
    argv = ["serve", "--run", str(run), "--port", "0"]
    if case in BAD_SERVE_ARGS:
        argv += case.split()
        expected_code, expected = BAD_SERVE_ARGS[case]
    else:
        spoil_checkpoint(run, case)
        expected_code, (expected, said) = 1, BAD_CHECKPOINTS[case]
    before = folder_state(run)
    with pytest.raises(SystemExit) as exited:
        code = moedp(argv)
        raise SystemExit(code)  # the command returned its exit code instead of raising
    out, err = capsys.readouterr()
    code = exited.value.code
    if isinstance(code, str):  # SystemExit("message"): Python prints it and exits 1
        err, code = err + code + "\n", 1
    assert code == expected_code, (code, err)
    last = err.strip().splitlines()[-1]
    assert expected in last and last.startswith("moedp serve"), err
    assert "Traceback" not in err + out and len(last) < 400, err
    if code == 1:
        assert err.strip().count("\n") == 0, err  # one line (a usage error may add argparse's usage)
        assert str(run) in last and said in last  # names the file and what is wrong with it
    assert folder_state(run) == before  # nothing written, nothing half-written
