"""A person steers the rollout from the terminal (the paper's Human_Control, Table 3).

While the episode plays, type a line and press Enter:
    3  or  place_red_cube     run that subtask next (its skill-map experts are forced until it is done)
    e5                        force expert 5 (0-based, as in routing.npz and skill_map.json) until
                              the next line
    r                         let the router decide again
    ?                         this help
Nothing typed means the router decides. The current camera view is written to a PNG file at
every policy call (the path is printed once); open it in an image viewer that reloads on change.
Input is read without blocking (select on stdin), so the rollout never waits for the keyboard;
when stdin is closed (EOF) or is not a readable file, the rollout goes on without input.
"""

from __future__ import annotations

import os
import select
import sys
from pathlib import Path
from typing import Sequence, TextIO

from moedp.control.base import Command, SkillController
from moedp.control.frames import save_png
from moedp.control.order import ControlError, describe_subtasks

ROUTER_WORDS = ("r", "router", "auto")
HELP_WORDS = ("?", "h", "help")


class LineReader:
    """Complete lines typed on a stream, read without blocking."""

    def __init__(self, stream=None):
        stream = sys.stdin if stream is None else stream
        try:
            self.fd: int | None = stream.fileno()
        except (AttributeError, OSError, ValueError):  # no real file behind it (e.g. captured stdin)
            self.fd = None
        self.closed = self.fd is None
        self._pending = b""

    def lines(self) -> list[str]:
        """Every line completed since the last call (stripped); [] when nothing was typed."""
        while not self.closed:
            try:
                ready, _, _ = select.select([self.fd], [], [], 0)
                chunk = os.read(self.fd, 4096) if ready else None
            except (OSError, ValueError):
                chunk = b""  # the descriptor went away: treat like EOF
            if chunk is None:
                break
            if not chunk:
                self.closed = True
                break
            self._pending += chunk
        *complete, self._pending = self._pending.split(b"\n")
        if self.closed and self._pending:  # a last line without a newline before EOF
            complete.append(self._pending)
            self._pending = b""
        return [line.decode(errors="replace").strip() for line in complete]


class TerminalController(SkillController):
    name = "terminal"
    interactive = True  # one env at a time (--workers 1), no progress bar over the person's view

    def __init__(
        self,
        skills,
        order: Sequence[int],
        max_experts: int,
        frame_path: str | Path,
        stdin=None,
        stdout: TextIO | None = None,
        camera: str = "agentview",
        size: int = 256,
        **expert_choice,
    ):
        super().__init__(skills, order, max_experts, **expert_choice)
        self.frame_request = (camera, size)
        self.frame_path = Path(frame_path)
        self.reader = LineReader(stdin)
        self.out = stdout or sys.stdout
        self.command: Command | None = None
        self._told_closed = self._greeted = False
        self._last_done: list[bool] | None = None

    def start_episode(self, env_index: int, info: dict) -> None:
        if env_index != 0:
            raise ControlError("the terminal controller drives one env at a time: use --workers 1")
        if not self._greeted:
            self._greeted = True
            self.say(__doc__.split("\n\n")[1])
            self.say(
                f"subtasks: {describe_subtasks(self.subtask_names)}; experts e0..e{self.num_experts - 1}"
            )
            self.say(f"camera view: {self.frame_path.resolve()} (rewritten at every policy call)")
        goal = ", ".join(self.subtask_names[i] for i in self.order)
        self.say(
            f"episode {info['episode_index']}: commanded order {goal}; the router decides until you type"
        )
        self.command, self._last_done = None, None
        if self.reader.closed:
            self._note_closed()

    def choose(self, env_index: int, obs: dict, info: dict) -> Command | None:
        if "frame" in info:
            save_png(info["frame"], self.frame_path)
        for line in self.reader.lines():
            self._apply(line)
        if self.reader.closed:
            self._note_closed()
        done = list(info["subtasks_done"])
        if done != self._last_done:
            finished = [n for n, d in zip(self.subtask_names, done) if d]
            self.say(f"step {info.get('step')}: done: {', '.join(finished) or 'nothing yet'}")
            self._last_done = done
        if self.command is not None and self.command.subtask is not None and done[self.command.subtask]:
            self.say(f"{self.subtask_names[self.command.subtask]} is done; the router decides until you type")
            self.command = None
        return self.command

    def say(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def _apply(self, line: str) -> None:
        word = line.lower()
        if not word:
            return
        if word in HELP_WORDS:
            self.say(__doc__.split("\n\n")[1])
        elif word in ROUTER_WORDS:
            self.command = None
            self.say("the router decides")
        elif word.startswith("e") and word[1:].isdigit():
            expert = int(word[1:])
            if expert >= self.num_experts:
                self.say(f"no expert {line!r}: experts are e0..e{self.num_experts - 1}")
                return
            self.command = Command(expert=expert)
            self.say(f"forcing expert {expert} (phase: {self.skills.phase_of(expert) or 'never dominant'})")
        elif word.isdigit() and 1 <= int(word) <= len(self.subtask_names):
            self._run_subtask(int(word) - 1)
        elif word in self.subtask_names:
            self._run_subtask(self.subtask_names.index(word))
        else:
            self.say(
                f"not understood: {line!r}; type a subtask ({describe_subtasks(self.subtask_names)}), "
                f"an expert e0..e{self.num_experts - 1}, r (router) or ? (help)"
            )

    def _run_subtask(self, index: int) -> None:
        self.command = Command(subtask=index)
        experts = list(self.subtask_experts(index))
        if self.expert_choice == "shares":
            experts = experts[: self.max_experts]
        self.say(f"running {self.subtask_names[index]} (experts {', '.join(f'e{e}' for e in experts)})")

    def _note_closed(self) -> None:
        if not self._told_closed:
            self.say("(no more input: stdin is closed or not readable; the rollout goes on)")
            self._told_closed = True


def build(setup) -> TerminalController:
    """The registered builder (moedp.control.registry): the camera view goes to --frame, else
    OUT/frame.png."""
    return TerminalController(
        setup.skills,
        setup.order,
        setup.max_experts,
        frame_path=setup.options.get("frame") or setup.out / "frame.png",
        **setup.choice,
    )
