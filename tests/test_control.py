"""moedp.control: commanded orders, the oracle, the terminal and VLM controllers, `moedp control`.

Real pieces throughout: a tiny untrained DiffusionPolicy on real pick_two_cubes envs, a real
HTTP server on 127.0.0.1 for the VLM, a real pipe for the terminal.
"""

import json
import os
import shutil
import subprocess
import sys
import textwrap
import threading
import time
from collections import deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from moedp.cli import main
from moedp.control import ControlError, OracleController, completion_order, followed_order, parse_order
from moedp.control.order import done_steps
from moedp.control.rollout import control_report
from moedp.control.vlm import ChatClient, VLMController, VLMFailure, VLMSettings, parse_choice
from moedp.evaluation.loop import eval_env_spec, evaluate
from moedp.evaluation.workers import WorkerPool
from moedp.policy import DiffusionPolicy
from moedp.skills.skill_map import skill_map_from_counts

import helpers

TASK = "pick_two_cubes"
NAMES = ["pick_green_cube", "place_green_cube", "pick_red_cube", "place_red_cube"]
RED_FIRST = [2, 3, 0, 1]
NUM_EXPERTS = 4
TA = 8


def skill_map(experts_of_subtask=((0, 1), (1,), (2, 3), (3,)), num_experts=NUM_EXPERTS):
    """A hand-made skill map: subtask s carried by the given experts (the first with share 0.8)."""
    counts = np.zeros((num_experts, len(NAMES)), dtype=np.int64)
    for s, experts in enumerate(experts_of_subtask):
        counts[experts[0], s] += 80
        for e in experts[1:]:
            counts[e, s] += 20
    return skill_map_from_counts(counts, NAMES, task=TASK)


def forced(override) -> dict[int, float] | None:
    if override is None:
        return None
    w = override.weights.numpy()
    return {int(i): round(float(w[i]), 3) for i in np.flatnonzero(w)}


def info(done, episode=0, **extra):
    index = next((i for i, d in enumerate(done) if not d), len(done))
    return {"subtasks_done": list(done), "subtask_index": index, "episode_index": episode, "step": 0, **extra}


# --- orders --------------------------------------------------------------------------------------
def test_orders_parse_numbers_names_and_objects():
    assert parse_order("3,4,1,2", NAMES) == RED_FIRST
    assert parse_order("pick_red_cube, place_red_cube,1,2", NAMES) == RED_FIRST
    assert parse_order("red_cube,green_cube", NAMES) == RED_FIRST
    with pytest.raises(
        ControlError, match=r"--order '3,4,1' leaves out place_green_cube; expected every subtask"
    ):
        parse_order("3,4,1", NAMES)
    with pytest.raises(ControlError, match="repeats pick_red_cube"):
        parse_order("3,3,4,1,2", NAMES)
    with pytest.raises(
        ControlError, match=r"subtask number 5 is out of range 1..4; subtasks: 1 pick_green_cube"
    ):
        parse_order("5,1,2,3", NAMES)
    with pytest.raises(ControlError, match="'blue_cube' is not a subtask number, subtask name or object"):
        parse_order("blue_cube,1,2,3,4", NAMES)


def test_success_needs_the_commanded_completion_order():
    commanded = [NAMES[i] for i in RED_FIRST]
    red_first = {"pick_green_cube": 200, "place_green_cube": 260, "pick_red_cube": 40, "place_red_cube": 120}
    episode = {"success": True, "subtasks_done": NAMES, "subtask_done_steps": red_first}
    assert completion_order(red_first, commanded) == commanded and followed_order(episode, commanded)
    demo_order = {"pick_green_cube": 40, "place_green_cube": 120, "pick_red_cube": 200, "place_red_cube": 260}
    assert not followed_order({**episode, "subtask_done_steps": demo_order}, commanded)
    assert not followed_order({**episode, "success": False}, commanded)
    unfinished = {**red_first, "place_green_cube": None}
    assert completion_order(unfinished, commanded) == commanded[:3]
    # the goal reached before the last place latched (the episode ends at the goal): done, in order
    at_goal = {**episode, "subtask_done_steps": unfinished, "steps": 270}
    assert done_steps(at_goal)["place_green_cube"] == 270 and followed_order(at_goal, commanded)
    assert not followed_order({**at_goal, "success": False}, commanded)


# --- oracle --------------------------------------------------------------------------------------
def test_oracle_forces_the_experts_of_the_next_subtask_of_the_commanded_order():
    oracle = OracleController(skill_map(), RED_FIRST, max_experts=2)
    oracle.reset(0, info([False] * 4))
    script = [  # simulator subtask state -> experts the oracle must force
        (
            [False, False, False, False],
            {2: 0.8, 3: 0.2},
        ),  # pick_red_cube first, though the demos start with green
        ([False, False, False, False], {2: 0.8, 3: 0.2}),
        ([False, False, True, False], {3: 1.0}),  # place_red_cube
        ([False, False, False, False], {2: 0.8, 3: 0.2}),  # the red cube was put back: pick it again
        ([False, False, True, True], {0: 0.8, 1: 0.2}),  # pick_green_cube
        ([True, False, True, True], {1: 1.0}),  # place_green_cube
        ([True, True, True, True], None),  # all done: the router decides
    ]
    for done, experts in script:
        assert forced(oracle.override(0, {}, info(done))) == experts, done
    log = oracle.logs[0]
    assert [c["command"] for c in log.commands] == [
        "pick_red_cube",
        "place_red_cube",
        "pick_red_cube",
        "pick_green_cube",
        "place_green_cube",
        "router",
    ]
    assert log.forced_calls == 6 and not log.fallbacks
    one = OracleController(skill_map(), RED_FIRST, max_experts=1)
    one.reset(0, info([False] * 4))
    assert forced(one.override(0, {}, info([False] * 4))) == {2: 1.0}  # capped at top_k experts


def test_oracle_refuses_a_subtask_the_skill_map_has_no_expert_for():
    counts = np.zeros((NUM_EXPERTS, 4), dtype=np.int64)
    counts[0, :3] = 10  # place_red_cube never seen
    with pytest.raises(ControlError, match="no expert for subtask 'place_red_cube'"):
        OracleController(skill_map_from_counts(counts, NAMES), RED_FIRST, max_experts=2)


# --- the simulator option ------------------------------------------------------------------------
def test_task_failure_false_lets_red_before_green_go_on():
    from moedp import sim

    outcomes = {}
    for task_failure in (True, False):
        env = sim.make_env(TASK, task_failure=task_failure)
        try:
            env.reset(seed=3)
            inside = env.world.pos("container") + np.array([0.03, 0.0, -0.03 + 0.01 + 0.025])
            env.world.set_pose("red_cube", inside, [1, 0, 0, 0])
            for _ in range(3):
                _, _, terminated, _, step_info = env.step(np.zeros(7))
            outcomes[task_failure] = (terminated, step_info["subtasks_done"], env.env_args["task_failure"])
        finally:
            env.close()
    assert outcomes[True] == (True, [False, False, True, True], True)  # the task's own order failure
    assert outcomes[False] == (False, [False, False, True, True], False)


# --- the override through evaluate's hook --------------------------------------------------------
def untrained_policy() -> DiffusionPolicy:
    return helpers.untrained_policy(TASK, NUM_EXPERTS, inference_steps=2)


def test_oracle_override_reaches_the_policy_and_changes_the_expert():
    policy = untrained_policy()
    with WorkerPool(eval_env_spec(policy, TASK, task_failure=False), size=1) as pool:
        free = evaluate(
            policy, TASK, episodes=1, pool=pool, max_steps=2 * TA, progress=False, task_failure=False
        ).episodes[0]
        router_choice = set(free["routing"]["indices"][0].tolist())
        # give pick_red_cube the two experts the router did not choose at the first call
        others = tuple(e for e in range(NUM_EXPERTS) if e not in router_choice)
        skills = skill_map(((0,), (1,), others, (3,)))
        oracle = OracleController(skills, RED_FIRST, max_experts=2)
        steered = evaluate(
            policy,
            TASK,
            episodes=1,
            pool=pool,
            max_steps=2 * TA,
            progress=False,
            controller=oracle,
            task_failure=False,
        ).episodes[0]
        # masked over every expert is the router's own choice; masked over `others` stays inside them
        masked = {}
        for name, allowed in (("all", tuple(range(NUM_EXPERTS))), ("others", others)):
            masked_oracle = OracleController(
                skill_map(((0,), (1,), allowed, (3,))),
                RED_FIRST,
                max_experts=2,
                expert_choice="masked",
                policy=policy,
            )
            masked[name] = evaluate(
                policy,
                TASK,
                episodes=1,
                pool=pool,
                max_steps=2 * TA,
                progress=False,
                controller=masked_oracle,
                task_failure=False,
            ).episodes[0]["routing"]
    routing = steered["routing"]
    assert routing["overridden"].all() and not free["routing"]["overridden"].any()
    np.testing.assert_array_equal(routing["indices"], [list(others)] * 2)
    np.testing.assert_allclose(routing["weights"], [[0.8, 0.2]] * 2)
    assert set(routing["indices"][0].tolist()).isdisjoint(router_choice)  # the expert really changed
    assert steered["subtask_done_steps"] == {name: None for name in NAMES}  # 16 steps: nothing done yet
    assert masked["all"]["overridden"].all()
    np.testing.assert_array_equal(masked["all"]["indices"], free["routing"]["indices"])
    np.testing.assert_allclose(masked["all"]["weights"], free["routing"]["weights"], rtol=1e-5)
    assert set(masked["others"]["indices"].ravel().tolist()) <= set(others)
    with pytest.raises(ControlError, match="--expert-choice masked needs the MoE-DP policy"):
        OracleController(skills, RED_FIRST, 2, expert_choice="masked")
    report = control_report([steered], [NAMES[i] for i in RED_FIRST], oracle)
    assert report["summary"] == {
        "episodes": 1,
        "successes": 0,
        "success_rate": 0.0,
        "task_successes": 0,
        "fallbacks": {},
    }
    assert report["episodes"][0]["forced_calls"] == 2 and report["episodes"][0]["completion_order"] == []


def test_masked_top1_forces_the_routers_best_allowed_expert_alone():
    policy = untrained_policy()
    with WorkerPool(eval_env_spec(policy, TASK, task_failure=False), size=1) as pool:
        free = evaluate(
            policy, TASK, episodes=1, pool=pool, max_steps=TA, progress=False, task_failure=False
        ).episodes[0]["routing"]
        runs = {}
        for name, allowed in (("all", tuple(range(NUM_EXPERTS))), ("others", (2, 3))):
            oracle = OracleController(
                skill_map(((0,), (1,), allowed, (3,))),
                RED_FIRST,
                max_experts=2,
                expert_choice="masked_top1",
                policy=policy,
            )
            runs[name] = evaluate(
                policy,
                TASK,
                episodes=1,
                pool=pool,
                max_steps=TA,
                progress=False,
                controller=oracle,
                task_failure=False,
            ).episodes[0]["routing"]
    best = int(np.argmax(free["probs"][0]))
    assert runs["all"]["indices"].tolist() == [[best]] and runs["all"]["weights"].tolist() == [[1.0]]
    assert runs["others"]["indices"].tolist() == [[2 + int(np.argmax(free["probs"][0][2:]))]]


# --- VLM against a real HTTP server --------------------------------------------------------------
class CannedVLM:
    """An OpenAI-style /chat/completions endpoint on 127.0.0.1 answering from a script of
    ("reply", text) | ("status", code) | ("sleep", seconds) | ("garbage", body)."""

    def __init__(self):
        self.script, self.requests = deque(), []
        canned = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                canned.requests.append(
                    {"path": self.path, "auth": self.headers.get("Authorization"), "body": body}
                )
                kind, value = canned.script.popleft() if canned.script else ("reply", '{"subtask": "done"}')
                if kind == "sleep":
                    time.sleep(value)
                    kind, value = "reply", '{"subtask": "pick_red_cube"}'
                if kind == "status":
                    payload, code = b'{"error": "internal"}', value
                elif kind == "garbage":
                    payload, code = value.encode(), 200
                else:
                    payload, code = (
                        json.dumps(
                            {"choices": [{"message": {"role": "assistant", "content": value}}]}
                        ).encode(),
                        200,
                    )
                try:
                    self.send_response(code)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(payload)))
                    self.end_headers()
                    self.wfile.write(payload)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (the timeout case)

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()


def test_vlm_replies_are_parsed_robustly():
    assert parse_choice('{"subtask": "place_red_cube"}', NAMES) == 3
    assert parse_choice('Sure.\n```json\n{"subtask": 3, "why": "green is in"}\n```', NAMES) == 2
    assert parse_choice('{"skill": "pick red cube"}', NAMES) == 2
    assert parse_choice('{"subtask": "done"}', NAMES) is None
    assert parse_choice("The green cube is in the box, so now place_red_cube.", NAMES) == 3
    assert parse_choice("Red is placed; next is subtask 1.", NAMES) == 0
    for bad in ("I cannot tell.", '{"subtask": "fly"}', '{"subtask": 9}'):
        with pytest.raises(VLMFailure) as failure:
            parse_choice(bad, NAMES)
        assert failure.value.kind == "malformed"


def test_vlm_controller_falls_back_to_the_router_and_counts_each_failure():
    with CannedVLM() as server:
        settings = VLMSettings.resolve(server.url, "canned-vl", api_key="k", timeout_s=0.5, every=2)
        controller = VLMController(
            skill_map(), RED_FIRST, 2, ChatClient(settings), knowledge="red cube first"
        )
        controller.reset(0, info([False] * 4))
        server.script.extend(
            [
                ("reply", 'Looking at it: {"subtask": "pick_red_cube"}'),
                ("reply", "no idea"),
                ("status", 500),
                ("sleep", 1.5),
                ("garbage", "<html>oops</html>"),
            ]
        )
        frame = np.zeros((16, 16, 3), dtype=np.uint8)
        decisions = [forced(controller.override(0, {}, info([False] * 4, frame=frame))) for _ in range(10)]
    pick_red = {2: 0.8, 3: 0.2}
    # every 2nd call asks; a good answer holds for the next call, a failure leaves the router in charge
    assert decisions == [pick_red, pick_red, None, None, None, None, None, None, None, None]
    log = controller.logs[0]
    assert log.queries == 5
    assert dict(log.fallbacks) == {"malformed": 2, "http_error": 1, "timeout": 1}
    assert [e.split(": ")[1] for e in controller.errors] == [
        "malformed",
        "http_error",
        "timeout",
        "malformed",
    ]
    first = server.requests[0]
    assert first["path"] == "/v1/chat/completions" and first["auth"] == "Bearer k"
    assert first["body"]["model"] == "canned-vl"
    system, user = first["body"]["messages"]
    assert "red cube first" in system["content"]
    goal, image = user["content"]
    assert "1) pick_red_cube; 2) place_red_cube; 3) pick_green_cube; 4) place_green_cube" in goal["text"]
    assert image["image_url"]["url"].startswith("data:image/png;base64,")


def test_vlm_missing_server_and_settings():
    with CannedVLM() as server:  # take a free port, then close it: nothing listens there
        url = server.url
    settings = VLMSettings.resolve(url, "m", timeout_s=2, every=1)
    controller = VLMController(skill_map(), RED_FIRST, 2, ChatClient(settings), knowledge="")
    controller.reset(0, info([False] * 4))
    assert controller.override(0, {}, info([False] * 4, frame=np.zeros((8, 8, 3), np.uint8))) is None
    assert dict(controller.logs[0].fallbacks) == {"unreachable": 1}
    env = {k: v for k, v in os.environ.items() if not k.startswith("MOEDP_VLM")}
    os.environ.clear()
    os.environ.update(env)
    with pytest.raises(ControlError, match=r"--vlm-url \(or MOEDP_VLM_URL\) is required"):
        VLMSettings.resolve(None, "m")
    os.environ["MOEDP_VLM_URL"], os.environ["MOEDP_VLM_MODEL"] = "http://h:1/v1/", "env-model"
    try:
        resolved = VLMSettings.resolve()
        assert (resolved.url, resolved.model, resolved.api_key) == ("http://h:1/v1", "env-model", None)
        with pytest.raises(ControlError, match="--vlm-every must be >= 1"):
            VLMSettings.resolve(every=0)
    finally:
        del os.environ["MOEDP_VLM_URL"], os.environ["MOEDP_VLM_MODEL"]


# --- terminal through a pipe ---------------------------------------------------------------------
TERMINAL_CHILD = textwrap.dedent("""
    import json, os, sys
    import numpy as np
    sys.path.insert(0, {tests!r})
    from test_control import skill_map, info
    from moedp.control.terminal import TerminalController

    go = os.fdopen(int(sys.argv[2]))  # the test writes a line here before each policy call
    controller = TerminalController(skill_map(), [2, 3, 0, 1], 2, frame_path=sys.argv[1], stdout=sys.stderr)
    controller.reset(0, info([False] * 4))
    for call, done in enumerate(json.loads(sys.argv[3])):
        if not go.readline():
            break
        frame = np.full((8, 8, 3), call, dtype=np.uint8)
        override = controller.override(0, {{}}, info(done, frame=frame, step=8 * call))
        weights = None if override is None else {{int(i): round(float(override.weights[i]), 3)
                                                  for i in np.flatnonzero(override.weights.numpy())}}
        print(json.dumps(weights), flush=True)
""")


def test_terminal_controller_driven_through_a_pipe(tmp_path):
    import imageio.v3 as iio

    states = [[False] * 4] * 6 + [[False, True, False, False]] * 2
    typed = [
        None,
        "3",
        "e1",
        "r",
        "bogus",
        "place_green_cube",
        None,
        None,
    ]  # None: nothing typed before the call
    go_read, go_write = os.pipe()
    frame = tmp_path / "frame.png"
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            TERMINAL_CHILD.format(tests=os.path.dirname(__file__)),
            str(frame),
            str(go_read),
            json.dumps(states),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        pass_fds=(go_read,),
        text=True,
    )
    os.close(go_read)
    results = []
    try:
        for call, line in enumerate(typed):
            if line is not None:
                child.stdin.write(line + "\n")
                child.stdin.flush()
            if call == len(typed) - 1:
                child.stdin.close()  # EOF: the person is gone, the rollout goes on
            os.write(go_write, b"go\n")
            results.append(json.loads(child.stdout.readline()))
    finally:
        os.close(go_write)
        chatter = child.stderr.read()  # not communicate(): it would flush the stdin we closed
        child.wait(timeout=60)
    assert child.returncode == 0, chatter
    pick_red, expert_1, place_green = {"2": 0.8, "3": 0.2}, {"1": 1.0}, {"1": 1.0}
    assert results == [None, pick_red, expert_1, None, None, place_green, None, None], chatter
    assert "not understood: 'bogus'" in chatter
    assert "place_green_cube is done; the router decides" in chatter
    assert "no more input" in chatter and str(frame.resolve()) in chatter
    assert iio.imread(frame)[0, 0, 0] == len(typed) - 1  # refreshed at every call


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("tmux") is None, reason="needs tmux")
def test_a_person_steers_the_rollout_from_a_real_terminal(tmp_path):
    """`moedp control --controller terminal` in tmux: read the screen, type while the episode plays."""
    run = tmp_path / "runs" / "tiny"
    helpers.untrained_policy(TASK, NUM_EXPERTS, inference_steps=10).save_pretrained(
        run / "checkpoints" / "best" / "policy"
    )
    (run / "config.json").write_text(
        json.dumps({"task": TASK, "method": "moe_dp", "policy": {"moe": {}}, "eval": {"sampler": "ddim"}})
    )
    skill_map().save(run / "skill_map.json")
    exit_file = tmp_path / "exit"
    command = (
        f"MUJOCO_GL=egl {sys.executable} -m moedp control --run {run} --controller terminal "
        f"--order 3,4,1,2 --episodes 2; echo $? > {exit_file}; sleep 600"
    )
    tmux = ["tmux", "-L", f"moedp-test-{os.getpid()}"]  # a private server: a user's sessions are not touched

    def screen() -> str:
        return subprocess.run(
            [*tmux, "capture-pane", "-p", "-S", "-200", "-t", "steer"], capture_output=True, text=True
        ).stdout

    def wait_for(text: str, timeout: float = 120) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if text in (shown := screen()):
                return shown
            time.sleep(0.1)
        raise AssertionError(f"{text!r} never appeared; the screen:\n{screen()}")

    subprocess.run([*tmux, "new-session", "-d", "-s", "steer", "-x", "200", "-y", "60", command], check=True)
    try:
        wait_for("episode 0: commanded order pick_red_cube")
        subprocess.run([*tmux, "send-keys", "-t", "steer", "3", "Enter"], check=True)
        wait_for("running pick_red_cube (experts e2, e3)")
        subprocess.run([*tmux, "send-keys", "-t", "steer", "e1", "Enter"], check=True)
        wait_for("forcing expert 1")
        subprocess.run([*tmux, "send-keys", "-t", "steer", "r", "Enter"], check=True)
        wait_for("the router decides\n")
        shown = wait_for("in the commanded order", timeout=300)
        end = time.monotonic() + 30
        while not exit_file.is_file() and time.monotonic() < end:
            time.sleep(0.1)
    finally:
        subprocess.run([*tmux, "kill-server"], capture_output=True)
    assert exit_file.read_text().strip() == "0", shown
    report = json.loads((run / "control" / "terminal-3-4-1-2" / "control.json").read_text())
    logged = [c for e in report["episodes"] for c in e["commands"]]
    # what was typed reached the policy, in the order typed, while the episode played
    assert [c["command"] for c in logged] == ["pick_red_cube", "e1", "router"], logged
    for episode in report["episodes"]:  # each at a later policy call than the one before
        steps = [c["step"] for c in episode["commands"]]
        assert steps == sorted(set(steps)), episode["commands"]
    assert sum(e["forced_calls"] for e in report["episodes"]) >= 2
    assert "0/2 in the commanded order" in shown


# --- the command ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_cli_runs_the_oracle_and_writes_control_json(tmp_path, capsys):
    run = tmp_path / "runs" / "tiny"
    untrained_policy().save_pretrained(run / "checkpoints" / "best" / "policy")
    (run / "config.json").write_text(
        json.dumps({"task": TASK, "method": "moe_dp", "policy": {"moe": {}}, "eval": {"sampler": "ddim"}})
    )
    skill_map().save(run / "skill_map.json")
    from helpers import exit_status

    status, err = exit_status(
        ["control", "--run", str(run), "--controller", "oracle", "--order", "red_cube,blue_cube"], capsys
    )
    assert status == 2 and "'blue_cube' is not a subtask number" in err
    assert (
        main(
            [
                "control",
                "--run",
                str(run),
                "--controller",
                "oracle",
                "--order",
                "red_cube,green_cube",
                "--episodes",
                "1",
                "--workers",
                "1",
                "--max-episode-steps",
                str(TA),
            ]
        )
        == 0
    )
    out = run / "control" / "oracle-3-4-1-2"
    report = json.loads((out / "control.json").read_text())
    assert report["order"] == [NAMES[i] for i in RED_FIRST] and report["summary"]["episodes"] == 1
    episode = report["episodes"][0]
    assert episode["commanded_order"] == report["order"] and episode["success"] is False
    assert episode["forced_calls"] == 1 and episode["commands"][0]["command"] == "pick_red_cube"
    assert json.loads((out / "eval.json").read_text())["settings"]["controller"] == "OracleController"
    assert (out / "routing.npz").is_file() and (out / "skill_map.json").is_file()


@pytest.mark.slow
def test_vlm_two_stages_through_the_cli(tmp_path, capsys):
    from moedp.demos.collect import collect

    data = tmp_path / "pick_two_cubes.hdf5"
    collect(TASK, 1, data, workers=1, progress=False)
    run = tmp_path / "runs" / "tiny"
    untrained_policy().save_pretrained(run / "checkpoints" / "best" / "policy")
    (run / "config.json").write_text(
        json.dumps(
            {
                "task": TASK,
                "method": "moe_dp",
                "policy": {"moe": {}},
                "data": {"dataset": str(data)},
                "eval": {"sampler": "ddim"},
            }
        )
    )
    skill_map().save(run / "skill_map.json")
    command = [
        "control",
        "--run",
        str(run),
        "--controller",
        "vlm",
        "--order",
        "3,4,1,2",
        "--vlm-model",
        "canned",
        "--vlm-every",
        "1",
        "--vlm-demo-frames",
        "1",
        "--vlm-size",
        "64",
        "--episodes",
        "1",
        "--workers",
        "1",
        "--max-episode-steps",
        str(2 * TA),
    ]
    with CannedVLM() as server:
        server.script.extend(
            [
                ("reply", "KNOWLEDGE: the green cube goes in first in the demos."),
                ("reply", '{"subtask": "pick_red_cube"}'),
                ("status", 500),
            ]
        )
        assert main([*command, "--vlm-url", server.url]) == 0
        stage1, *stage2 = server.requests
        server.script.extend([("reply", '{"subtask": "pick_red_cube"}')] * 2)
        # the same folder again (--overwrite): the knowledge base now comes from the cache
        assert main([*command, "--vlm-url", server.url, "--overwrite"]) == 0
        assert len(server.requests) == 3 + 2
    parts = stage1["body"]["messages"][0]["content"]
    images = [p for p in parts if p["type"] == "image_url"]
    captions = [p["text"] for p in parts if p["type"] == "text" and p["text"].startswith("Frame at step")]
    assert len(images) == len(captions) == 4  # one frame per subtask
    assert "skill 1 'pick_green_cube' in progress; expert e" in captions[0]
    assert "KNOWLEDGE" in stage2[0]["body"]["messages"][0]["content"]
    cached = json.loads((run / "vlm_knowledge.json").read_text())
    assert cached["text"].startswith("KNOWLEDGE") and cached["key"]["model"] == "canned"
    report = json.loads((run / "control" / "vlm-3-4-1-2" / "control.json").read_text())
    assert report["knowledge"]["source"] == "cache" and report["vlm"]["model"] == "canned"
    assert "api_key" not in report["vlm"]
    episode = report["episodes"][0]
    assert episode["queries"] == 2 and episode["forced_calls"] == 2 and episode["fallbacks"] == {}
    out = capsys.readouterr().out
    assert "fallbacks to the router: http_error 1" in out  # the first run


# --- --context demo: what the forced experts are shown -------------------------------------------
@pytest.fixture(scope="module")
def two_demos(tmp_path_factory) -> str:
    from moedp.demos.collect import collect

    path = tmp_path_factory.mktemp("demos") / "pick_two_cubes.hdf5"
    collect(TASK, 2, path, workers=1, progress=False)
    return str(path)


@pytest.fixture(scope="module")
def demo_context(two_demos, tmp_path_factory):
    """The untrained policy's demo context, built from a run folder that trained on two_demos."""
    from moedp.control.context import DemoContext

    run = tmp_path_factory.mktemp("run")
    (run / "config.json").write_text(json.dumps({"task": TASK, "data": {"dataset": two_demos}}))
    policy = untrained_policy()
    return policy, DemoContext.from_run(policy, TASK, run)


def test_object_columns_group_the_layout_by_object():
    from moedp import sim
    from moedp.control.context import object_columns

    env = sim.make_env("duck_place_drawer_close")
    try:
        objects = object_columns(
            env.object_layout, env.world.movable_names, [f.name for f in env.task.fixtures()]
        )
    finally:
        env.close()
    by_name = {o.name: o for o in objects}
    assert list(by_name) == ["bowl", "duck", "drawer"]
    assert by_name["duck"].columns.tolist() == list(range(10, 20))
    assert (by_name["duck"].pos, by_name["duck"].to_eef) == (slice(10, 13), slice(17, 20))
    assert by_name["drawer"].columns.tolist() == [20] and by_name["drawer"].pos is None


def test_demo_context_shows_the_green_cube_placed_while_red_goes_first(two_demos, demo_context):
    from moedp.data.hdf5 import DemoFile

    _, context = demo_context
    with DemoFile(two_demos) as f:
        demo = f.read_demo(f.demos[0], ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"])
        labels = f.subtask_labels(f.demos[0])
    first = {k: v[0] for k, v in demo["obs"].items()}  # both cubes on the table, the robot at home

    # red first: pick_red_cube is commanded with nothing done; in its demos green is already in
    shown = context.view(first, 2, [False] * 4)
    red = slice(10, 20)  # the red cube's features; green's are 0:10
    np.testing.assert_array_equal(shown["object"][red], first["object"][red])  # the real red cube
    assert not np.allclose(shown["object"][0:3], first["object"][0:3])
    pick_red_steps = context.demo_obs["object"][context.rows[2]]
    assert any(np.array_equal(shown["object"][0:7], step[0:7]) for step in pick_red_steps)
    np.testing.assert_allclose(shown["object"][7:10], shown["object"][0:3] - first["robot0_eef_pos"])
    assert np.linalg.norm(shown["object"][0:2] - np.array([0.02, 0.18])) < 0.03  # in the container
    for key in ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"):
        np.testing.assert_array_equal(shown[key], first[key])
    assert [o.name for o in context.replaced(2, [False] * 4)] == ["green_cube"]
    # then green, with red already in: red is shown on the table as in pick_green_cube's demos
    assert [o.name for o in context.replaced(0, [False, False, True, True])] == ["red_cube"]
    # the demonstrated order: every object is as the demos had it, the observation is not touched
    late = {k: v[int(np.flatnonzero(labels == 2)[0])] for k, v in demo["obs"].items()}
    assert context.view(late, 2, [True, True, False, False]) is late
    assert context.view(first, 0, [False] * 4) is first


def test_oracle_with_demo_context_changes_what_the_policy_sees(demo_context):
    policy, context = demo_context
    episodes = {}
    with WorkerPool(eval_env_spec(policy, TASK, task_failure=False), size=1) as pool:
        for name, ctx, order in (
            ("real", None, RED_FIRST),
            ("demo", context, RED_FIRST),
            ("demo, demonstrated order", context, [0, 1, 2, 3]),
        ):
            oracle = OracleController(
                skill_map(), order, max_experts=2, expert_choice="masked", policy=policy, context=ctx
            )
            episodes[name] = evaluate(
                policy,
                TASK,
                episodes=1,
                pool=pool,
                max_steps=TA,
                progress=False,
                controller=oracle,
                task_failure=False,
            ).episodes[0]["routing"]
    # the masked router reads the shown observation: red first with the demo context routes differently
    assert not np.allclose(episodes["real"]["probs"], episodes["demo"]["probs"])
    # nothing to replace in the demonstrated order: exactly the real observation's routing
    free = OracleController(skill_map(), [0, 1, 2, 3], max_experts=2, expert_choice="masked", policy=policy)
    with WorkerPool(eval_env_spec(policy, TASK, task_failure=False), size=1) as pool:
        plain = evaluate(
            policy,
            TASK,
            episodes=1,
            pool=pool,
            max_steps=TA,
            progress=False,
            controller=free,
            task_failure=False,
        ).episodes[0]["routing"]
    np.testing.assert_array_equal(plain["probs"], episodes["demo, demonstrated order"]["probs"])
