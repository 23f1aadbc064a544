"""Image observations: shape, dtype, and upright orientation."""

import mujoco
import numpy as np

from moedp import sim


def project(model, data, camera: str, point, size: int) -> tuple[float, float]:
    """Pixel (row, col) of a world point in an upright image (row 0 at the top)."""
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    local = data.cam_xmat[cam].reshape(3, 3).T @ (point - data.cam_xpos[cam])  # camera looks along -z, y up
    f = 0.5 * size / np.tan(np.deg2rad(model.cam_fovy[cam]) / 2)
    return size / 2 - f * local[1] / -local[2], size / 2 + f * local[0] / -local[2]


def test_image_obs_are_84x84_uint8_and_upright():
    env = sim.make_env("pick_two_cubes", observations="image", seed=0)
    try:
        obs, _ = env.reset(seed=0)
        for cam in ("agentview", "robot0_eye_in_hand"):
            img = obs[f"{cam}_image"]
            assert img.shape == (84, 84, 3) and img.dtype == np.uint8
            assert img.std() > 5, f"{cam} image is blank"
        img = obs["agentview_image"].astype(int)
        # The red cube's pixels sit where the camera model projects it; a flipped image would
        # put them at the mirrored row.
        red = (img[..., 0] > 120) & (img[..., 1] < 80) & (img[..., 2] < 80)
        assert red.sum() >= 3, "red cube not visible in agentview"
        rows, cols = np.nonzero(red)
        row, col = project(env.world.model, env.world.data, "agentview", env.world.pos("red_cube"), 84)
        assert abs(rows.mean() - row) < 4 and abs(cols.mean() - col) < 4
        assert abs((83 - rows.mean()) - row) > 8, "test is not discriminative for this scene"
        big = env.render(camera="agentview", size=128)
        assert big.shape == (128, 128, 3) and big.dtype == np.uint8
    finally:
        env.close()


def test_render_without_reflections_changes_only_the_mirror_pass():
    """Evaluation videos skip the table's reflection (EnvSpec.video_reflections): the frame keeps its
    size and scene, and a later full render still has the reflection (the flag does not stick)."""
    env = sim.make_env("kitchen_cleanup", seed=0)
    try:
        env.reset(seed=0)
        full = env.render(camera="agentview", size=96).astype(int)
        plain = env.render(camera="agentview", size=96, reflections=False).astype(int)
        again = env.render(camera="agentview", size=96).astype(int)
    finally:
        env.close()
    assert plain.shape == full.shape == (96, 96, 3)
    changed = np.abs(full - plain).max(axis=-1) > 8
    assert 0 < changed.mean() < 0.5, "the reflection is a part of the frame, not all of it"
    np.testing.assert_array_equal(again, full)
