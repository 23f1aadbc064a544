"""`moedp serve` overhead: round-trip latency of `act` over a loopback WebSocket vs the same
prediction in-process, batch 1, for the cpu_lowdim and cpu_image presets (MoE-DP, untrained
weights, the presets' DDIM-10 sampling). Prints p50 / p95 of both, their difference, and the
transport time (round trip minus the server's reported compute_ms, paired per call); figures only.

With --flood, instead: a good client's `act` p50 / p95 on a server with a token, idle, then while
an unauthenticated client sends one ~7 MB message of tiny array maps after another (the attack
of issue 28; the target is a p95 within 2x of the idle one).

With --decode-attack: a good client's `act` p50 / p95 alone, then with one and with two
authenticated attackers (each its own process) sending expensive messages as fast as the server
answers them: issue 45's 7.9 MiB of 2.75 M one-letter strings, alternating with the costliest
shape the header walk has to count (7.9 MiB of 15-entry lists, refused at MAX_OBJECTS values).

    python benchmarks/bench_server.py [--repeats 50] [--threads 1] [--task table_cleanup]
        [--presets cpu_lowdim ...]
    python benchmarks/bench_server.py --flood [--repeats 100] [--presets cpu_lowdim]
    python benchmarks/bench_server.py --decode-attack [--repeats 100] [--presets cpu_lowdim]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from moedp.policy import DiffusionPolicy
from moedp.serve.client import PolicyClient
from moedp.serve.server import PolicyServer, PolicyService
from moedp.training.presets import make_preset

OBJECT_DIM = 30  # table_cleanup's object vector (the presets infer it from data)


def build(preset: str, task: str) -> DiffusionPolicy:
    config = make_preset(preset, task, "moe_dp").policy
    config.encoder.lowdim = {k: OBJECT_DIM if d < 0 else d for k, d in config.encoder.lowdim.items()}
    torch.manual_seed(0)
    policy = DiffusionPolicy(config)
    stats = {k: {"min": -np.ones(d), "max": np.ones(d)} for k, d in config.encoder.lowdim.items()}
    stats["action"] = {"min": -np.ones(config.action_dim), "max": np.ones(config.action_dim)}
    policy.fit_normalizer(stats)
    return policy.eval()


def observation(policy: DiffusionPolicy, rng: np.random.Generator) -> dict[str, np.ndarray]:
    enc = policy.config.encoder
    obs = {k: rng.normal(size=d).astype(np.float32) for k, d in enc.lowdim.items()}
    obs |= {k: rng.integers(0, 256, (*enc.image_size, 3), dtype=np.uint8) for k in enc.cameras}
    return obs


def in_process_ms(policy: DiffusionPolicy, obs: dict, repeats: int) -> list[float]:
    """What a robot script embedding the policy pays: history of To steps, predict, to numpy."""
    to = policy.config.n_obs_steps
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        batch = {k: torch.from_numpy(np.stack([v] * to))[None] for k, v in obs.items()}
        batch = {k: v.float() if v.dtype != torch.uint8 else v for k, v in batch.items()}
        policy.predict_action(batch, generator=torch.Generator().manual_seed(i)).action[0].numpy()
        times.append((time.perf_counter() - start) * 1e3)
    return times


def server_ms(url: str, obs: dict, repeats: int) -> tuple[list[float], list[float]]:
    """Round trips, and round trip minus the server's own time in the policy (paired per call,
    so a busy machine slowing the policy down does not blur the transport overhead)."""
    times, overheads = [], []
    with PolicyClient(url) as client:
        client.act(obs, seed=0)  # connection and first-call warm-up
        for i in range(repeats):
            start = time.perf_counter()
            result = client.act(obs, seed=i)
            times.append((time.perf_counter() - start) * 1e3)
            overheads.append(times[-1] - result.compute_ms)
    return times, overheads


def flood_message(megabytes: float = 7.0) -> bytes:
    """One request of tiny array maps (~30 bytes each): a Python hook each, were it decoded."""
    import msgpack

    tiny = {"dtype": "uint8", "shape": [1], "bytes": b"\x00"}
    count = int(megabytes * 1e6 / len(msgpack.packb(tiny)))
    return msgpack.packb({"id": 1, "method": "act", "params": {"observation": {"x": [tiny] * count}}})


def attack(url: str, token: str | None, stop, sent) -> None:
    """Connect and send flood_message(), again and again (its own process, as a remote client is)."""
    from websockets.exceptions import InvalidStatus, WebSocketException
    from websockets.sync.client import connect

    from moedp.serve.protocol import authorization_header

    payload = flood_message()
    headers = {"Authorization": authorization_header(token)} if token else None
    while not stop.is_set():
        try:
            with connect(url, max_size=None, additional_headers=headers) as ws:
                while not stop.is_set():
                    ws.send(payload)
                    ws.recv(timeout=30)  # bad_request: over the decode limits
                    with sent.get_lock():
                        sent.value += 1
        except InvalidStatus:  # refused at the handshake (401): the message never goes out
            with sent.get_lock():
                sent.value += 1
        except (WebSocketException, OSError, TimeoutError):
            pass


def flood(policy: DiffusionPolicy, obs: dict, repeats: int) -> None:
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    with PolicyServer(PolicyService(policy), port=0, token="good", max_message_bytes=16 * 2**20) as server:

        def good_client() -> list[float]:
            times = []
            with PolicyClient(server.url, token="good") as client:
                client.act(obs, seed=0)
                for i in range(repeats):
                    start = time.perf_counter()
                    client.act(obs, seed=i)
                    times.append((time.perf_counter() - start) * 1e3)
            return times

        idle = np.percentile(good_client(), [50, 95])
        print(f"good client act p50 / p95, idle: {idle[0]:.2f} / {idle[1]:.2f} ms")
        for label, token in (("unauthenticated", None), ("authenticated (over the decode limits)", "good")):
            stop, sent = context.Event(), context.Value("i", 0)
            attacker = context.Process(target=attack, args=(server.url, token, stop, sent), daemon=True)
            attacker.start()
            while sent.value < 2:  # the attacker is up and flooding
                time.sleep(0.05)
            started, before = time.perf_counter(), sent.value
            loaded = np.percentile(good_client(), [50, 95])
            seconds, count = time.perf_counter() - started, sent.value - before
            stop.set()
            attacker.join(30)
            print(
                f"  while an {label} client sends {len(flood_message()) / 1e6:.1f} MB messages ({count} "
                f"tries, {count / seconds:.1f}/s, all refused): {loaded[0]:.2f} / {loaded[1]:.2f} ms, p95 "
                f"{loaded[1] / idle[1]:.2f}x idle",
                flush=True,
            )
        with PolicyClient(server.url, token="good") as client:
            client.info()
        print("server up throughout")


def expensive_messages(megabytes: float = 7.9) -> list[bytes]:
    """Issue 45's message (42 lists of 65536 one-letter strings: ~400 ms to decode in full) and one
    whose lists are short (15 entries), so that only counting the values refuses it."""
    import msgpack

    lists = int(megabytes * 2**20 / (2 * 65536))
    strings = msgpack.packb(
        {"id": 1, "method": "act", "params": {"observation": {f"k{i}": ["a"] * 65536 for i in range(lists)}}}
    )
    short_lists = msgpack.packb(
        {
            "id": 2,
            "method": "act",
            "params": {"observation": {"x": [["a"] * 15] * int(megabytes * 2**20 / 31)}},
        }
    )
    return [strings, short_lists]


def expensive_attack(url: str, token: str, stop, sent) -> None:
    """Send expensive_messages() one after the other, each as soon as the last was answered."""
    from websockets.exceptions import WebSocketException
    from websockets.sync.client import connect

    from moedp.serve.protocol import authorization_header

    payloads = expensive_messages()
    headers = {"Authorization": authorization_header(token)}
    while not stop.is_set():
        try:
            with connect(url, max_size=None, additional_headers=headers, compression=None) as ws:
                while not stop.is_set():
                    ws.send(payloads[sent.value % len(payloads)])
                    ws.recv(timeout=60)
                    with sent.get_lock():
                        sent.value += 1
        except (WebSocketException, OSError, TimeoutError):
            pass


def decode_attack(policy: DiffusionPolicy, obs: dict, repeats: int) -> None:
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    sizes = ", ".join(f"{len(m) / 2**20:.1f}" for m in expensive_messages())
    with PolicyServer(PolicyService(policy), port=0, token="good", max_message_bytes=16 * 2**20) as server:

        def good_client() -> np.ndarray:
            times = []
            with PolicyClient(server.url, token="good") as client:
                client.act(obs, seed=0)
                for i in range(repeats):
                    start = time.perf_counter()
                    client.act(obs, seed=i)
                    times.append((time.perf_counter() - start) * 1e3)
            return np.percentile(times, [50, 95])

        cpu = time.process_time()  # this process: the server and the good client, not the attackers
        idle = good_client()
        cpu_per_call = (time.process_time() - cpu) / (repeats + 1)
        print(f"good client act p50 / p95, alone: {idle[0]:.2f} / {idle[1]:.2f} ms", flush=True)
        for attackers in (1, 2):
            stop, sent = context.Event(), context.Value("i", 0)
            processes = [
                context.Process(target=expensive_attack, args=(server.url, "good", stop, sent), daemon=True)
                for _ in range(attackers)
            ]
            for process in processes:
                process.start()
            while sent.value < 2 * attackers:  # every attacker is up
                time.sleep(0.05)
            started, before, cpu = time.perf_counter(), sent.value, time.process_time()
            loaded = good_client()
            seconds, count = time.perf_counter() - started, sent.value - before
            # the server's CPU time per attacking message: all of this process's, less the good client's
            attack_cpu_ms = (time.process_time() - cpu - cpu_per_call * (repeats + 1)) / max(1, count) * 1e3
            stop.set()
            for process in processes:
                process.join(60)
            print(
                f"  with {attackers} attacker(s) sending {sizes} MiB messages ({count} answered, "
                f"{count / seconds:.1f}/s, ~{attack_cpu_ms:.1f} ms of server CPU each): {loaded[0]:.2f} / "
                f"{loaded[1]:.2f} ms, p95 {loaded[1] / idle[1]:.2f}x alone",
                flush=True,
            )
        with PolicyClient(server.url, token="good") as client:
            client.info()
        print("server up throughout")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--task", default="table_cleanup")
    parser.add_argument("--presets", nargs="+", default=["cpu_lowdim", "cpu_image"])
    parser.add_argument(
        "--flood", action="store_true", help="latency under an unauthenticated 7 MB flood instead"
    )
    parser.add_argument(
        "--decode-attack",
        action="store_true",
        help="latency alone, beside one and beside two clients sending expensive messages",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    if args.decode_attack:
        policy = build(args.presets[0], args.task)
        print(f"preset {args.presets[0]}, batch 1, {args.repeats} calls each, torch threads {args.threads}")
        decode_attack(policy, observation(policy, rng), args.repeats)
        return
    if args.flood:
        policy = build(args.presets[0], args.task)
        print(f"preset {args.presets[0]}, batch 1, {args.repeats} calls each, torch threads {args.threads}")
        flood(policy, observation(policy, rng), args.repeats)
        return
    print(f"batch 1, {args.repeats} calls each, torch threads {args.threads}; latency in ms")
    print(
        f"{'preset':<11} {'in-process p50/p95':>19} {'server p50/p95':>16} {'difference p50':>15} "
        f"{'transport p50/p95':>18}"
    )
    for preset in args.presets:
        policy = build(preset, args.task)
        obs = observation(policy, rng)
        in_process_ms(policy, obs, 3)  # warm-up
        with PolicyServer(PolicyService(policy), port=0) as server:
            # interleave the two measurements so that load changes hit both alike
            local, remote, transport = [], [], []
            for _ in range(5):
                local += in_process_ms(policy, obs, max(1, args.repeats // 5))
                times, overheads = server_ms(server.url, obs, max(1, args.repeats // 5))
                remote, transport = remote + times, transport + overheads
        lp, rp, tp = (np.percentile(x, [50, 95]) for x in (local, remote, transport))
        print(
            f"{preset:<11} {lp[0]:>9.2f} / {lp[1]:>7.2f} {rp[0]:>7.2f} / {rp[1]:>6.2f} "
            f"{rp[0] - lp[0]:>+15.2f} {tp[0]:>8.2f} / {tp[1]:>6.2f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
