"""The kept camera-image MoE-DP (results/image) acts on frames the simulator renders: with no
retraining its first steps take the gripper to the green cube (the demonstrated first pick), and
with the same frames blanked they do not, so the approach comes from the images."""

from pathlib import Path

import numpy as np

from moedp import sim
from moedp.evaluation.loop import eval_seed
from moedp.policy import DiffusionPolicy
from moedp.policy.runner import PolicyRunner

WEIGHTS = (
    Path(__file__).resolve().parents[1]
    / "results/image/pick_two_cubes/moe_dp/seed0/checkpoints/latest/policy"
)
STEPS = 64  # 8 chunks: from home to the first cube in the demos


def approach(policy, env, blank: bool) -> tuple[float, float]:
    """The gripper's distance (m) to the green cube at the start and its closest over the first
    STEPS steps of the first evaluation scene (`moedp eval`'s episode 0)."""
    obs, _ = env.reset(seed=eval_seed(0, 0))
    runner = PolicyRunner(policy)
    runner.reset(seed=0)
    start = closest = float(np.linalg.norm(env.world.eef_pos - env.world.pos("green_cube")))
    for _ in range(STEPS):
        if blank:
            obs = {k: np.zeros_like(v) if k.endswith("_image") else v for k, v in obs.items()}
        obs, *_ = env.step(runner.select_action(obs))
        closest = min(closest, float(np.linalg.norm(env.world.eef_pos - env.world.pos("green_cube"))))
    return start, closest


def test_kept_image_policy_reaches_the_first_cube_from_rendered_frames():
    policy = DiffusionPolicy.from_pretrained(WEIGHTS).eval()
    assert policy.config.encoder.cameras == ("agentview_image", "robot0_eye_in_hand_image")
    assert "object" not in policy.config.encoder.lowdim  # no object poses: only the frames show the cubes
    env = sim.make_env("pick_two_cubes", observations="image", seed=0)
    try:
        start, seen = approach(policy, env, blank=False)
        _, unseen = approach(policy, env, blank=True)
    finally:
        env.close()
    assert start > 0.15  # the gripper starts far from the cube
    assert seen < 0.03, f"with rendered frames the gripper came no closer than {seen:.3f} m to the green cube"
    assert unseen > 0.08, (
        f"with blanked frames the gripper still came within {unseen:.3f} m of the green cube"
    )
