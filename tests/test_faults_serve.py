"""`moedp serve` against hostile input, over real loopback sockets: no non-finite value reaches a
robot, an unauthenticated client cannot make the server decode its payload, limits hold, and the
server keeps serving throughout (a bounded fuzz run at the end)."""

import argparse
import time

import msgpack
import numpy as np
import pytest
import torch
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from moedp.policy import NonFiniteError, RouterOverride
from moedp.serve.client import PolicyClient, PolicyServerError
from moedp.commands.serve import resolve_token
from moedp.serve.protocol import MAX_CONTAINERS, pack, request, unpack
from moedp.serve.server import TOKEN_ENV, PolicyServer, PolicyService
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
        with pytest.raises(PolicyServerError, match=r"bad_request: observation 'object': 1 value\(s\) NaN, inf"):
            client.act(spoiled, seed=1)
        # the next good step conditions on [step 0, step 2]: the refused one left no trace
        result = client.act(observation(2), seed=2)
    expected = in_process(policy, [observation(0), observation(2)], seed=2).action[0].numpy()
    assert np.isfinite(result.action).all() and result.step == 2
    np.testing.assert_array_equal(result.action, expected)


def test_non_finite_observation_sent_as_a_list_is_refused(server):
    with connect(server.url) as ws:
        answer = exchange(ws, pack(request("act", {"observation": {
            "robot0_eef_pos": [0.0, float("nan"), 0.0], "object": [0.0] * 4}})))
        assert answer["error"]["type"] == "bad_request" and "'robot0_eef_pos'" in answer["error"]["message"]
        answer = exchange(ws, pack(request("act", {"observation": {
            "robot0_eef_pos": [0.0, 1e300, 0.0], "object": ["a", "b", None, {}]}})))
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


def test_decode_limits_refuse_a_message_of_too_many_maps(server):
    with connect(server.url, max_size=None) as ws:
        answer = exchange(ws, tiny_maps_message(MAX_CONTAINERS + 1))
        assert answer["error"]["type"] == "bad_request"
        assert f"at most {MAX_CONTAINERS} maps and arrays" in answer["error"]["message"]
        answer = exchange(ws, msgpack.packb({"id": 1, "method": "info", "params": [[]] * 70_000}))
        assert "exceeds max_array_len" in answer["error"]["message"]
        assert exchange(ws, pack(request("info", request_id=2)))["ok"]  # the connection stays usable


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
    valid += [pack(request("override", {"experts": {1: 0.5, 2: 0.5}})), pack(request("info")), pack(request("reset"))]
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
            data = bytearray(msgpack.packb({"id": i, "method": "act", "params": {"observation": {
                k: [float(x) for x in rng.choice([0.0, np.nan, np.inf, 1e300, -1e-300, 7.0], size=d)]
                for k, d in LOWDIM.items()}}}))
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
    from moedp.run_folder.skill_map import skill_map_from_counts

    values = [None, True, -1, 2**64 - 1, 1.5, float("nan"), "x", "²", b"\x00", [], [1, "a"], {}, {"a": 1}, {1: 2.0},
              {"dtype": "float32", "shape": [0], "bytes": b""}, np.zeros(3, np.float32), np.zeros((2, 2), np.uint8)]
    skills = skill_map_from_counts(np.array([[0, 0], [0, 6], [10, 0], [0, 4]]), ["reach", "grasp"])
    tried, kinds = 0, set()
    with PolicyServer(PolicyService(policy, skills), port=0) as srv, connect(srv.url) as ws:
        for method in ("info", "reset", "act", "override", None, 3):
            for key in ("observation", "seed", "experts", "skill", "none"):
                for value in values:
                    params = {key: value, **({"observation": observation(0)} if key == "seed" else {})}
                    answer = exchange(ws, pack({"id": tried, "method": method, "params": params}))
                    tried += 1
                    assert answer["ok"] or answer["error"]["type"] in ("bad_request", "policy_error"), (params, answer)
                    kinds.add("ok" if answer["ok"] else answer["error"]["type"])
        for params in (None, 1, "x", [], [1]):
            answer = exchange(ws, pack({"id": 1, "method": "info", "params": params}))
            assert answer["ok"] is False and answer["error"]["type"] == "bad_request", answer
    print(f"{tried} requests of every method x param x type: replies {sorted(kinds)}")
