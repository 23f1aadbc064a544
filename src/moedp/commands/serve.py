"""`moedp serve`: serve a run's policy to a robot over WebSocket.

    moedp serve --run runs/tc_moe [--host 127.0.0.1] [--port 8765] [--token-file F] [--checkpoint latest|best]
        [--prefetch Q [--blend replace|crossfade]] [--simulate-latency-ms MS]

Loads the run's EMA policy (best, else latest, unless --checkpoint says) and, for MoE-DP, the
run's skill map (RUN/skill_map.json, written by `moedp analyze`) so that clients can force
experts by subtask name. Any host but a loopback address needs a token: --token, --token-file
or the MOEDP_SERVE_TOKEN environment variable (the last two keep it out of `ps`).
--prefetch Q serves `step` asynchronously: the next chunk is predicted while the robot executes
the last Q actions of the current one (moedp.policy.runner).
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from moedp.commands import CHECKPOINT_DEFAULT, CHECKPOINT_HELP, RUN_HELP, UsageError, positive
from moedp.policy.precision import PRECISION_HELP, PRECISIONS
from moedp.policy.prefetch import BLEND_HELP, BLENDS
from moedp.serve.protocol import (
    DEFAULT_IDLE_TIMEOUT_S,
    DEFAULT_MAX_CONNECTIONS,
    DEFAULT_MAX_MESSAGE_BYTES,
    DEFAULT_PORT,
    TOKEN_ENV,
    is_loopback,
)

MAX_MESSAGE_MB = 1024  # past this a "message" is a file transfer, not an observation


def port_number(text: str) -> int:
    """argparse type for --port: an integer in [0, 65535] (0: any free port)."""
    port = int(text)
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"must be in [0, 65535] (0: any free port), got {text}")
    return port


port_number.__name__ = "int"  # argparse names the type in its "invalid int value" message


def finite_positive(limit: float = math.inf):
    """argparse type for sizes and durations: a finite number > 0 (and <= limit)."""

    def parse(text: str) -> float:
        value = float(text)
        if not 0 < value < math.inf:  # also refuses NaN
            raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
        if value > limit:
            raise argparse.ArgumentTypeError(f"must be at most {limit:g}, got {text}")
        return value

    parse.__name__ = "float"  # argparse names the type in its "invalid float value" message
    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", required=True, type=Path, help=RUN_HELP)
    parser.add_argument("--checkpoint", help=CHECKPOINT_HELP + CHECKPOINT_DEFAULT)
    parser.add_argument(
        "--host", default="127.0.0.1", help="address to bind (default 127.0.0.1; others need a token)"
    )
    parser.add_argument(
        "--port", type=port_number, default=DEFAULT_PORT, help=f"default {DEFAULT_PORT}; 0 picks a free one"
    )
    parser.add_argument(
        "--token",
        help="shared secret every connection must present (required off loopback; "
        "visible in ps: prefer --token-file or $" + TOKEN_ENV + ")",
    )
    parser.add_argument(
        "--token-file", type=Path, help="read the token from this file's first line (any UTF-8)"
    )
    parser.add_argument(
        "--device", default="cpu", help="torch device for the policy, e.g. cuda (default cpu)"
    )
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32", help=PRECISION_HELP)
    parser.add_argument("--sampler", choices=("ddpm", "ddim"), help="default: the run's own sampler")
    parser.add_argument(
        "--num-inference-steps", type=positive(int), help="denoising steps (default: the run's)"
    )
    parser.add_argument(
        "--prefetch",
        type=int,
        default=0,
        metavar="Q",
        help="asynchronous step: predict the next chunk while the robot executes the last Q "
        "actions of the current one, so it never waits for a prediction that takes under Q "
        "control steps (0: synchronous, the default; at most horizon - n_obs_steps - "
        "n_action_steps, 6 for the presets)",
    )
    parser.add_argument("--blend", choices=BLENDS, default="replace", help=BLEND_HELP + " (default replace)")
    parser.add_argument(
        "--simulate-latency-ms",
        type=float,
        default=0.0,
        metavar="MS",
        help="add MS to every prediction, to try a control loop against a slower computer "
        "or network (default 0)",
    )
    parser.add_argument(
        "--max-message-mb",
        type=finite_positive(MAX_MESSAGE_MB),
        default=DEFAULT_MAX_MESSAGE_BYTES / 2**20,
        help="largest request accepted, in MiB (bigger ones close the connection, code 1009)",
    )
    parser.add_argument(
        "--idle-timeout-s",
        type=finite_positive(),
        default=DEFAULT_IDLE_TIMEOUT_S,
        help=f"close a connection silent this long (default {DEFAULT_IDLE_TIMEOUT_S:g})",
    )
    parser.add_argument(
        "--max-connections",
        type=positive(int),
        default=DEFAULT_MAX_CONNECTIONS,
        help=f"connections open at once; more get HTTP 503 (default {DEFAULT_MAX_CONNECTIONS})",
    )


def resolve_token(args: argparse.Namespace) -> str | None:
    """--token, else --token-file's first line, else $MOEDP_SERVE_TOKEN, else None."""
    if args.token is not None and args.token_file is not None:
        raise UsageError("give --token or --token-file, not both")
    token = args.token
    if args.token_file is not None:
        try:
            lines = args.token_file.read_bytes().decode("utf-8").splitlines()
            token = lines[0] if lines else ""
        except (OSError, UnicodeDecodeError) as err:
            raise UsageError(f"--token-file {args.token_file}: cannot read a UTF-8 token ({err})") from None
        if not token:
            raise UsageError(f"--token-file {args.token_file} is empty")
    elif token is None:
        token = os.environ.get(TOKEN_ENV) or None
    if token is not None and not token:
        raise UsageError("--token is empty")
    return token


def check_device(name: str) -> str | None:
    """Why --device cannot run the policy here (None: it can): not a torch device, or one this
    machine lacks. Checked before anything is loaded."""
    import torch

    from moedp.commands.checks import device_problem

    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        return f"--device {name}: not a torch device; expected cpu, cuda, cuda:N or mps"
    if device.type not in ("cpu", "cuda", "mps"):
        return f"--device {name}: the server runs on cpu, cuda or mps, not {device.type}"
    return device_problem(name)  # a GPU this machine lacks


def prefetch_problem(prefetch: int, run_config: dict) -> str | None:
    """Why --prefetch does not suit the run's policy (None: it does), from its config alone."""
    from moedp.commands.checks import chunk_shape
    from moedp.policy.prefetch import check_prefetch

    try:
        check_prefetch(prefetch, "replace", chunk_shape(run_config))
    except ValueError as err:
        return f"--prefetch: {err}"
    return None


def run(args: argparse.Namespace) -> int:
    token = resolve_token(args)
    if not is_loopback(args.host) and not token:  # before loading anything
        raise UsageError(
            f"--host {args.host} needs --token, --token-file or ${TOKEN_ENV} (every "
            "connection must present it); bind to 127.0.0.1 for local use"
        )
    problem = check_device(args.device)
    if problem is not None:
        raise UsageError(problem)
    if not 0 <= args.simulate_latency_ms < math.inf:
        raise UsageError(
            f"--simulate-latency-ms must be a finite number >= 0, got {args.simulate_latency_ms:g}"
        )
    if args.blend != "replace" and not args.prefetch:
        raise UsageError(f"--blend {args.blend} blends prefetched chunks: give --prefetch Q too")
    from moedp.policy import CheckpointError, DiffusionPolicy
    from moedp.policy.precision import apply_precision
    from moedp.run_folder import RunFolderError, open_run
    from moedp.serve.server import PolicyServer, PolicyService
    from moedp.skills.skill_map import SkillMap, SkillMapError

    try:
        run = open_run(args.run)
        problem = prefetch_problem(args.prefetch, run.read_config())
        if problem is not None:
            raise UsageError(problem)
        name, path = run.resolve_checkpoint(args.checkpoint)
        policy = DiffusionPolicy.from_pretrained(path, map_location=args.device)
        precision_note = apply_precision(policy, args.precision, args.device)
        skills_path = run.skill_map_path
        skills = SkillMap.load(skills_path) if policy.moe is not None and skills_path.is_file() else None
        service = PolicyService(
            policy,
            skills,
            args.sampler,
            args.num_inference_steps,
            args.prefetch,
            args.blend,
            args.simulate_latency_ms / 1e3,
        )
        server = PolicyServer(
            service,
            host=args.host,
            port=args.port,
            token=token,
            max_message_bytes=int(args.max_message_mb * 2**20),
            idle_timeout_s=args.idle_timeout_s,
            max_connections=args.max_connections,
        )
    except (RunFolderError, CheckpointError, SkillMapError, ValueError) as err:
        raise SystemExit(f"moedp serve: {err}") from None
    c = policy.config
    print(
        f"moedp serve: {args.run} ({name}, {'MoE-DP' if policy.moe is not None else 'DP'}), "
        f"obs {sorted([*c.encoder.lowdim, *c.encoder.cameras])}, action {c.n_action_steps} x {c.action_dim}, "
        f"skills {'from ' + str(skills_path) if skills else 'none'}; "
        f"{f'prefetch {args.prefetch} ({args.blend})' if args.prefetch else 'synchronous'}; {precision_note}"
    )
    try:
        server.start()
    except (OSError, OverflowError) as err:  # e.g. address already in use
        raise SystemExit(f"moedp serve: cannot listen on {args.host}:{args.port} ({err})") from None
    print(f"listening on {server.url}{' (token required)' if token else ''}; Ctrl-C stops", flush=True)
    try:
        server.wait()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0
