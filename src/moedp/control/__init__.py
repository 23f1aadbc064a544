"""Inference-time control of MoE-DP (paper Sec. III-C, IV-F): force the router's experts to
command a subtask order the demonstrations never showed.

    from moedp.control import OracleController, parse_order
    skills = load_or_build_skill_map("runs/p2c_moe")             # moedp.skills.build
    order = parse_order("3,4,1,2", skills.subtask_names)         # red cube first
    controller = OracleController(skills, order, max_experts=policy.config.moe.top_k)
    result = evaluate(policy, "pick_two_cubes", episodes=10, controller=controller, task_failure=False)

Controllers: `oracle.OracleController` (reads the simulator's subtask state), `terminal.TerminalController`
(a person types), `vlm.VLMController` (an OpenAI-compatible VLM, two stages), chosen by name from
`registry.CONTROLLERS`. `rollout.run_control` (`moedp control`) runs one and judges every episode
against the commanded order.
"""

from moedp.control.order import ControlError, completion_order, followed_order, next_unfinished, parse_order

# The controllers import torch (through the policy's RouterOverride): loaded on first use, so that
# `moedp control --help`, which imports this package, stays instant.
_LAZY = {
    "Command": "moedp.control.base",
    "SkillController": "moedp.control.base",
    "OracleController": "moedp.control.oracle",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "Command",
    "ControlError",
    "OracleController",
    "SkillController",
    "completion_order",
    "followed_order",
    "next_unfinished",
    "parse_order",
]
