"""moedp.policy.runner: the step-wise runner's windows and queue, and per-episode noise."""

import numpy as np
import pytest
import torch

from moedp.policy import DiffusionConfig, DiffusionPolicy, EncoderConfig, MoEConfig, PolicyConfig, UnetConfig
from moedp.policy.moe import RouterOverride
from moedp.policy.runner import PolicyRunner, predict_chunks

from helpers import RecordPredictions

LOWDIM = {"robot0_eef_pos": 3, "object": 4}
TO, TA = 2, 8


@pytest.fixture(scope="module")
def policy():
    config = PolicyConfig(
        encoder=EncoderConfig(cameras=(), lowdim=dict(LOWDIM)),
        moe=MoEConfig(num_experts=4, top_k=2),
        unet=UnetConfig(down_dims=(8, 16), step_embed_dim=8),
        diffusion=DiffusionConfig(num_train_timesteps=20, sampler="ddim", num_inference_steps=3),
    )
    torch.manual_seed(0)
    policy = DiffusionPolicy(config)
    stats = {k: {"min": -np.ones(d) * 30, "max": np.ones(d) * 30} for k, d in LOWDIM.items()}
    stats["action"] = {"min": -np.ones(7) * 0.5, "max": np.ones(7) * 0.5}
    policy.fit_normalizer(stats)
    return policy.eval()


def observation(t: int) -> dict[str, np.ndarray]:
    """Step t is recognisable: eef_pos[0] == t."""
    rng = np.random.default_rng(t)
    return {"robot0_eef_pos": np.array([t, *rng.normal(size=2)]), "object": rng.normal(size=4)}


def test_select_action_predicts_every_ta_steps_on_the_last_to_observations(policy):
    runner = PolicyRunner(policy)
    runner.reset(seed=5)
    with RecordPredictions(policy) as rec:
        actions = [runner.select_action(observation(t)) for t in range(2 * TA + 1)]
    # predictions at steps 0, Ta, 2 Ta; the window at step t is (t-1, t), step 0 repeated at the start
    assert [w["robot0_eef_pos"][0, :, 0].tolist() for w in rec.windows] == [
        [0, 0],
        [TA - 1, TA],
        [2 * TA - 1, 2 * TA],
    ]
    assert runner.predictions == 3 and runner.steps == 2 * TA + 1 and len(runner.actions) == TA - 1
    # the first chunk is executed in order: the same as one in-process prediction with that noise
    obs = {k: torch.from_numpy(np.stack([observation(0)[k]] * TO)[None]).float() for k in LOWDIM}
    expected = (
        policy.predict_action(obs, generator=torch.Generator().manual_seed(5)).action[0].double().numpy()
    )
    np.testing.assert_allclose(np.stack(actions[:TA]), expected, atol=1e-6)
    assert runner.routing.probs.shape == (TO, 4)
    runner.reset()  # a new episode starts with a fresh window and an empty queue
    assert runner.needs_prediction and runner.steps == 0 and runner.routing is None


def test_a_view_changes_what_the_policy_is_shown_not_what_was_observed(policy):
    runner = PolicyRunner(policy)
    runner.reset(seed=5)
    runner.view = lambda obs: {**obs, "object": obs["object"] * 0 + 7.0}
    with RecordPredictions(policy) as rec:
        runner.select_action(observation(0))
        runner.actions.clear()
        runner.view = None  # lasts until changed
        runner.select_action(observation(1))
    assert (rec.windows[0]["object"] == 7.0).all() and (rec.windows[1]["object"] != 7.0).all()
    np.testing.assert_array_equal(runner.history[-1]["object"], observation(1)["object"])


def test_an_episodes_chunk_does_not_depend_on_the_episodes_beside_it(policy):
    """Per-episode noise: the same episode seed gives the same chunk alone or in a batch (in
    any row). With one generator shared by the batch, episode 7's row would get other noise."""

    def runner(seed, t):
        r = PolicyRunner(policy)
        r.reset(seed=seed)
        r.observe(observation(t))
        return r

    alone = runner(7, 3)
    predict_chunks([alone])
    first, beside = runner(11, 4), runner(7, 3)
    assert predict_chunks([first, beside]) == [first, beside]
    np.testing.assert_allclose(np.stack(beside.actions), np.stack(alone.actions), atol=1e-5)
    assert not np.allclose(np.stack(first.actions), np.stack(alone.actions), atol=1e-3)
    # the same for a batch of three with the episode in the last row, and with an override group beside it
    forced = runner(13, 5)
    forced.override = RouterOverride.expert(1, 4)
    rows = [runner(11, 4), runner(12, 4), forced, runner(7, 3)]
    predict_chunks(rows)
    np.testing.assert_allclose(np.stack(rows[-1].actions), np.stack(alone.actions), atol=1e-5)
    assert rows[2].routing.overridden and rows[2].routing.indices[-1].tolist() == [1]
    assert not rows[-1].routing.overridden


def test_predict_chunks_skips_runners_with_queued_actions_and_take_actions_empties_the_queue(policy):
    a, b = PolicyRunner(policy), PolicyRunner(policy)
    for r in (a, b):
        r.reset(seed=1)
        r.observe(observation(0))
    predict_chunks([a])
    queued = np.stack(a.actions)
    assert predict_chunks([a, b]) == [b]  # a still has its chunk
    np.testing.assert_array_equal(a.take_actions(), queued)
    assert a.needs_prediction and a.take_actions().shape == (0, 7)


def test_bad_use_is_named(policy):
    runner = PolicyRunner(policy)
    with pytest.raises(ValueError, match="no observation yet"):
        predict_chunks([runner])
    with pytest.raises(ValueError, match=r"for one episode .*\(2, 4\)"):
        runner.override = RouterOverride(torch.ones(2, 4))
    runner.observe(observation(0))
    with pytest.raises(ValueError, match="noise must have shape"):
        policy.predict_action(
            {k: v[None].float() for k, v in runner.window().items()}, noise=torch.zeros(1, 3, 7)
        )


def predicted_sequence(policy, window: dict, seed_draws: list[torch.Tensor], draw: int) -> np.ndarray:
    """The whole (H, Da) sequence predict_action gives for one window and a given initial noise."""
    obs = {k: v[None].float() for k, v in window.items()}
    return policy.predict_action(obs, noise=seed_draws[draw][None]).action_pred[0].double().numpy()


def test_a_prefetching_runner_asks_at_the_steps_of_a_plain_one_and_uses_the_chunk_one_step_later(policy):
    q = 3
    runner = PolicyRunner(policy, prefetch=q)
    runner.reset(seed=5)
    generator = torch.Generator().manual_seed(5)  # the noise the runner draws, chunk after chunk
    noise = [torch.randn((policy.config.horizon, 7), generator=generator) for _ in range(3)]
    with RecordPredictions(policy) as rec:
        actions = [runner.select_action(observation(t)) for t in range(2 * TA + 1)]
    # asked for at steps 0 (empty queue), Ta and 2 Ta, from those steps' windows: what a plain
    # runner predicts from, but it keeps Ta + q + 1 actions, so the queue never runs dry
    assert [w["robot0_eef_pos"][0, :, 0].tolist() for w in rec.windows] == [[0, 0], [TA - 1, TA]]
    assert runner.pending is not None and runner.pending.first_step == 2 * TA
    assert runner.predictions == 2 and runner.last_lag == 1 and runner.chunk_length == TA + q + 1
    start = TO - 1
    obs0 = {k: torch.from_numpy(np.stack([observation(0)[k]] * TO)).float() for k in LOWDIM}
    first = predicted_sequence(policy, obs0, noise, 0)
    np.testing.assert_allclose(np.stack(actions[: TA + 1]), first[start : start + TA + 1], atol=1e-6)
    # the chunk asked for at step Ta covers steps Ta, Ta + 1, ...: from step Ta + 1 on it is used
    window = {k: v[0] for k, v in rec.windows[1].items()}
    second = predicted_sequence(policy, window, noise, 1)
    np.testing.assert_allclose(np.stack(actions[TA + 1 :]), second[start + 1 : start + 1 + TA], atol=1e-6)
    assert len(runner.actions) == q  # steps 2 Ta + 1 ... 2 Ta + q still from the second chunk


def test_crossfade_ramps_from_the_queued_actions_to_the_new_chunk(policy):
    q = 4
    replace, crossfade = PolicyRunner(policy, prefetch=q), PolicyRunner(policy, prefetch=q, blend="crossfade")
    for runner in (replace, crossfade):
        runner.reset(seed=3)
        for t in range(TA + 1):
            runner.select_action(observation(t))
        assert runner.pending is not None and len(runner.actions) == q  # asked for at step Ta
    old = np.stack(list(crossfade.actions))  # steps Ta + 1 ... Ta + q of the first chunk
    a, b = replace.select_action(observation(TA + 1)), crossfade.select_action(observation(TA + 1))
    new = np.concatenate([a[None], np.stack(list(replace.actions))])  # the second chunk from step Ta + 1 on
    both = len(old)
    weight = (np.arange(1, both + 1) / (both + 1))[:, None]
    blended = np.concatenate([b[None], np.stack(list(crossfade.actions))])
    np.testing.assert_allclose(blended[:both], (1 - weight) * old + weight * new[:both], atol=1e-12)
    np.testing.assert_array_equal(blended[both:], new[both:])
    assert not np.allclose(blended[0], new[0])  # the first steps lean on the old chunk


def test_a_chunk_asked_for_before_a_reset_is_dropped(policy):
    runner = PolicyRunner(policy, prefetch=2)
    runner.reset(seed=1)
    for t in range(TA + 1):
        runner.select_action(observation(t))
    request = runner.pending
    assert request is not None
    from moedp.policy.runner import predict_requests

    chunk = predict_requests([request])[0]
    runner.reset(seed=2)
    assert not runner.receive_chunk(chunk) and runner.needs_prediction and runner.predictions == 0


def test_prefetch_beyond_the_horizon_is_refused(policy):
    top = policy.config.horizon - TO - TA
    PolicyRunner(policy, prefetch=top)
    with pytest.raises(ValueError, match=rf"prefetch must be an integer in \[0, {top}\].*got {top + 1}"):
        PolicyRunner(policy, prefetch=top + 1)
    with pytest.raises(ValueError, match="blend must be one of"):
        PolicyRunner(policy, prefetch=1, blend="average")
