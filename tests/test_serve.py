"""`moedp serve` over real loopback sockets: the policy a robot gets must be the policy in-process."""

import json
import os
import subprocess
import sys
import threading

import msgpack
import numpy as np
import pytest
import torch

from moedp.cli import main as moedp
from moedp.policy import DiffusionConfig, DiffusionPolicy, EncoderConfig, MoEConfig, PolicyConfig, UnetConfig
from moedp.run_folder import SKILL_MAP_FILE
from moedp.serve.client import PolicyClient, PolicyServerError
from moedp.serve.protocol import pack, request, unpack
from moedp.serve.server import PolicyServer, PolicyService
from moedp.skills.skill_map import skill_map_from_counts

LOWDIM = {"robot0_eef_pos": 3, "object": 4}
MAX_BYTES = 64 * 1024


def tiny_policy(moe: bool = True) -> DiffusionPolicy:
    config = PolicyConfig(
        encoder=EncoderConfig(cameras=(), lowdim=dict(LOWDIM)),
        moe=MoEConfig(num_experts=4, top_k=2) if moe else None,
        unet=UnetConfig(down_dims=(8, 16), step_embed_dim=8),  # tiny: 300+ predictions in this file
        diffusion=DiffusionConfig(num_train_timesteps=20, sampler="ddim", num_inference_steps=2),
    )
    torch.manual_seed(0)
    policy = DiffusionPolicy(config)
    stats = {k: {"min": -np.ones(d), "max": np.ones(d) * 3} for k, d in LOWDIM.items()}
    stats["action"] = {"min": -np.ones(7) * 0.5, "max": np.ones(7) * 0.5}
    policy.fit_normalizer(stats)
    return policy.eval()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run folder as `moedp train` leaves it: config.json, checkpoints/latest/policy, skill_map.json."""
    run = tmp_path_factory.mktemp("run")
    tiny_policy().save_pretrained(run / "checkpoints" / "latest" / "policy")
    (run / "config.json").write_text(json.dumps({"method": "moe_dp", "task": None, "policy": {"moe": {}}}))
    # expert 2 carries "reach", experts 1 and 3 carry "grasp"
    counts = np.array([[0, 0], [0, 6], [10, 0], [0, 4]])
    skill_map_from_counts(counts, ["reach", "grasp"]).save(run / SKILL_MAP_FILE)
    return run


@pytest.fixture(scope="module")
def policy(run_dir):
    return DiffusionPolicy.from_pretrained(run_dir / "checkpoints" / "latest" / "policy")


@pytest.fixture
def server(policy, run_dir):
    from moedp.skills.skill_map import SkillMap

    with PolicyServer(
        PolicyService(policy, SkillMap.load(run_dir / SKILL_MAP_FILE)), port=0, max_message_bytes=MAX_BYTES
    ) as srv:
        yield srv


def observation(t: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(t)
    return {k: rng.normal(size=d).astype(np.float32) for k, d in LOWDIM.items()}


def in_process(policy, steps: list[dict], seed: int):
    """What the server should compute for this history: the last To steps, the first repeated."""
    to = policy.config.n_obs_steps
    history = [steps[0]] * max(0, to - len(steps)) + steps[-to:]
    obs = {k: torch.from_numpy(np.stack([h[k] for h in history]))[None] for k in LOWDIM}
    return policy.predict_action(obs, generator=torch.Generator().manual_seed(seed))


def test_act_round_trip_matches_in_process(server, policy):
    steps = [observation(t) for t in range(3)]
    with PolicyClient(server.url) as client:
        info = client.info()
        assert info["observation"]["object"]["shape"] == [4] and info["num_experts"] == 4
        assert info["skills"] == ["reach", "grasp"]
        for t in range(3):
            result = client.act(steps[t], seed=100 + t)
            expected = in_process(policy, steps[: t + 1], seed=100 + t)
            assert result.step == t + 1 and result.compute_ms > 0
            assert result.action.shape == (8, 7) and result.action.dtype == np.float32
            np.testing.assert_array_equal(result.action, expected.action[0].numpy())
            np.testing.assert_array_equal(result.routing["indices"], expected.routing.indices[0].numpy())
            np.testing.assert_allclose(result.routing["probs"], expected.routing.probs[0].numpy())
        # after reset, the history restarts: the first step is repeated again
        client.reset()
        result = client.act(steps[2], seed=7)
        np.testing.assert_array_equal(result.action, in_process(policy, [steps[2]], seed=7).action[0].numpy())
        # no seed: fresh noise each call
        a, b = client.act(steps[0]).action, client.act(steps[0]).action
        assert not np.array_equal(a, b)


def test_override_changes_the_experts_used(server):
    obs = observation(0)
    with PolicyClient(server.url) as client:
        free = client.act(obs, seed=1)
        assert not free.routing["overridden"]
        assert client.override(experts=[0]) == {"experts": [0], "weights": [1.0]}
        forced = client.act(obs, seed=1)
        assert forced.routing["overridden"] and (forced.routing["indices"] == 0).all()
        assert not np.array_equal(forced.action, free.action)
        # by skill, through the run's skill map: "grasp" is experts 1 and 3, weighted 0.6 / 0.4
        assert client.override(skill="grasp")["experts"] == [1, 3]
        by_skill = client.act(obs, seed=1).routing
        assert sorted(by_skill["indices"][-1].tolist()) == [1, 3]
        np.testing.assert_allclose(sorted(by_skill["weights"][-1].tolist()), [0.4, 0.6], rtol=1e-6)
        with pytest.raises(PolicyServerError, match="unknown subtask 'fly'"):
            client.override(skill="fly")
        with pytest.raises(PolicyServerError, match=r"out of range \[0, 4\)"):
            client.override(experts=[9])
        assert client.override() is None
        assert not client.act(obs, seed=1).routing["overridden"]
    with PolicyClient(server.url) as other:  # overrides belong to a connection
        assert not other.act(obs, seed=1).routing["overridden"]


def raw_exchange(url: str, payload) -> dict:
    from websockets.sync.client import connect

    with connect(url) as ws:
        ws.send(payload)
        return unpack(ws.recv(timeout=10))


def test_bad_messages_get_error_replies_and_the_server_survives(server):
    cases = {
        b"\xc1 not msgpack": "not valid msgpack",
        msgpack.packb([1, 2, 3]): "must be a msgpack map",
        pack(request("fly")): "unknown method 'fly'",
        pack(
            request("act", {"observation": {"object": np.zeros(4, np.float32)}})
        ): "missing key(s) ['robot0_eef_pos']",
        pack(
            request("act", {"observation": {**observation(0), "object": np.zeros(5, np.float32)}})
        ): "'object': expected a numeric array of shape (4,)",
        pack(
            request("act", {"observation": observation(0), "seed": -1})
        ): "seed must be a non-negative integer",
        pack(request("override", {"experts": [1], "skill": "reach"})): "exactly one of",
        msgpack.packb(
            {
                "id": 3,
                "method": "act",
                "params": {
                    "observation": {"object": {"dtype": "float32", "shape": [4], "bytes": b"\x00" * 3}}
                },
            }
        ): "needs 16 bytes, got 3",
        msgpack.packb(
            {
                "id": 4,
                "method": "act",
                "params": {
                    "observation": {"object": {"dtype": "object", "shape": [1], "bytes": b"\x00" * 8}}
                },
            }
        ): "dtype 'object' not allowed",
        "a text frame": "expected a binary WebSocket frame",
    }
    for payload, message in cases.items():
        answer = raw_exchange(server.url, payload)
        assert answer["ok"] is False and message in answer["error"]["message"], (payload, answer)
        assert answer["error"]["type"] == "bad_request"
    # oversized: the WebSocket layer refuses it (close 1009) before it is buffered
    with PolicyClient(server.url) as client:
        with pytest.raises(PolicyServerError, match="1009"):
            client.act({**observation(0), "object": np.zeros(MAX_BYTES, np.float32)})
    with PolicyClient(server.url) as client:  # still serving
        assert client.act(observation(0), seed=0).action.shape == (8, 7)


def test_client_disconnecting_mid_request_does_not_break_the_server(server):
    from websockets.sync.client import connect

    for _ in range(3):
        ws = connect(server.url)
        ws.send(pack(request("act", {"observation": observation(0), "seed": 0})))
        ws.close()  # gone before the reply
    with PolicyClient(server.url) as client:
        assert client.act(observation(1), seed=0).action.shape == (8, 7)


def test_token_is_required_when_set(policy):
    with PolicyServer(PolicyService(policy), port=0, token="s3cret") as srv:
        for token in (None, "wrong"):
            with pytest.raises(PolicyServerError, match="unauthorized: HTTP 401"):
                PolicyClient(srv.url, token=token)
        with PolicyClient(srv.url, token="s3cret") as client:
            assert client.act(observation(0), seed=0).action.shape == (8, 7)
    with pytest.raises(ValueError, match="needs --token"):
        PolicyServer(PolicyService(policy), host="0.0.0.0", port=0)


@pytest.mark.slow
def test_many_sequential_and_concurrent_requests(server):
    with PolicyClient(server.url) as client:
        for t in range(200):
            assert client.act(observation(t % 7), seed=t).action.shape == (8, 7)
    errors, counts = [], [0] * 4

    def robot(i: int) -> None:
        try:
            with PolicyClient(server.url) as client:
                for t in range(25):
                    result = client.act(observation(t), seed=t)
                    assert result.step == t + 1  # each connection has its own history
                    counts[i] += 1
        except Exception as err:  # surfaced below
            errors.append(err)

    threads = [threading.Thread(target=robot, args=(i,)) for i in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(60)
    assert not errors and counts == [25] * 4


@pytest.mark.slow
def test_cli_serves_a_run(run_dir, policy):
    process = subprocess.Popen(
        [sys.executable, "-m", "moedp", "serve", "--run", str(run_dir), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    try:
        lines = []
        for line in process.stdout:  # wait for the address it bound
            lines.append(line)
            if line.startswith("listening on "):
                break
        assert lines and lines[-1].startswith("listening on "), "".join(lines)
        url = lines[-1].split()[2].rstrip(";")
        with PolicyClient(url) as client:
            result = client.act(observation(0), seed=5)
        np.testing.assert_array_equal(
            result.action, in_process(policy, [observation(0)], seed=5).action[0].numpy()
        )
    finally:
        process.terminate()
        process.wait(10)


def test_cli_refuses_open_host_without_token(run_dir):
    with pytest.raises(SystemExit, match="needs --token"):
        moedp(["serve", "--run", str(run_dir), "--host", "0.0.0.0"])
