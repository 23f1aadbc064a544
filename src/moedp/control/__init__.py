"""Inference-time control of MoE-DP (paper Sec. III-C, IV-F): force the router's experts to
command a subtask order the demonstrations never showed.

    from moedp.control import OracleController, parse_order
    skills = load_or_build_skill_map("runs/p2c_moe")             # moedp.analysis.skills
    order = parse_order("3,4,1,2", skills.subtask_names)         # red cube first
    controller = OracleController(skills, order, max_experts=policy.config.moe.top_k)
    result = evaluate(policy, "pick_two_cubes", episodes=10, controller=controller, task_failure=False)

Controllers: `oracle.OracleController` (reads the simulator's subtask state), `terminal.TerminalController`
(a person types), `vlm.VLMController` (an OpenAI-compatible VLM, two stages). CLI: `moedp control`
(`command.py`), which also judges every episode against the commanded order.
"""

from moedp.control.base import Command, SkillController
from moedp.control.oracle import OracleController
from moedp.control.order import ControlError, completion_order, followed_order, next_unfinished, parse_order

__all__ = ["Command", "ControlError", "OracleController", "SkillController", "completion_order", "followed_order",
           "next_unfinished", "parse_order"]
