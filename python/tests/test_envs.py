"""The gymnasium envs: gym-aloha's interface, check_env, and the same episodes as `mimic eval sim`."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mimic  # noqa: F401  (registers the envs)

IDS = ["mimic/AlohaTransferCube-v0", "mimic/AlohaInsertion-v0"]


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("obs_type", ["pixels", "pixels_agent_pos", "state"])
def test_check_env(env_id, obs_type):
    # Default size (480x640) at fast render quality: check_env steps and resets a handful of times.
    env = gymnasium.make(env_id, obs_type=obs_type, render_quality="fast")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


@pytest.mark.parametrize("env_id,env_dim", [(IDS[0], 7), (IDS[1], 14)])
def test_spaces_and_keys_match_gym_aloha(env_id, env_dim):
    env = gymnasium.make(env_id, obs_type="pixels_agent_pos", render_quality="fast")
    assert env.spec.max_episode_steps == 400
    space = env.observation_space
    assert set(space.spaces) == {"pixels", "agent_pos"}
    assert space["pixels"]["top"].shape == (480, 640, 3) and space["pixels"]["top"].dtype == np.uint8
    assert space["agent_pos"].shape == (14,) and space["agent_pos"].dtype == np.float64
    assert env.action_space.shape == (14,) and env.action_space.dtype == np.float32
    assert float(env.action_space.low[0]) == -1.0 and float(env.action_space.high[0]) == 1.0
    obs, info = env.reset(seed=5)
    assert info == {"is_success": False}
    assert obs["pixels"]["top"].shape == (480, 640, 3) and obs["pixels"]["top"].dtype == np.uint8
    assert obs["pixels"]["top"].std() > 5, "the top camera rendered a flat image"
    obs, reward, terminated, truncated, info = env.step(obs["agent_pos"].astype(np.float32))
    assert reward in (0, 1, 2, 3, 4) and not terminated and not truncated and info["is_success"] is False
    frame = env.render()
    assert frame.shape == (480, 640, 3)
    env.close()
    state_env = gymnasium.make(env_id, obs_type="state")
    obs, _ = state_env.reset(seed=5)
    assert set(obs) == {"agent_pos", "environment_state"} and obs["environment_state"].shape == (env_dim,)
    np.testing.assert_allclose(obs["environment_state"], mimic._native.sample_objects(env.unwrapped.task, 5), atol=1e-6)
    state_env.close()


def test_reset_seed_is_reproducible_and_unseeded_resets_differ():
    env = gymnasium.make(IDS[0], obs_type="state")
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    np.testing.assert_array_equal(a["environment_state"], b["environment_state"])
    c, _ = env.reset()
    assert not np.array_equal(a["environment_state"], c["environment_state"])
    env.close()


def test_bad_options_are_clear_errors():
    with pytest.raises(ValueError, match="obs_type"):
        gymnasium.make(IDS[0], obs_type="depth")
    with pytest.raises(ValueError, match="render_quality"):
        gymnasium.make(IDS[0], render_quality="ultra")
    env = gymnasium.make(IDS[0], obs_type="state")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="14 values"):
        env.step(np.zeros(7, dtype=np.float32))
    env.close()


def test_the_episode_of_eval_sim(bc_run):
    """A seed and a policy give the episode `mimic eval sim` ran: same reward stages, same length."""
    config, summary = bc_run
    report = mimic.eval_sim(summary["run_dir"], task="transfer_cube", episodes=4, seed=0)
    # Not a comparison of four idle episodes: this seeded run's BC lifts the cube in one of them.
    assert max(ep["max_reward"] for ep in report["per_episode"]) > 0, report["per_episode"]
    policy = mimic.load_policy(summary["run_dir"])
    env = gymnasium.make(IDS[0], obs_type="state")
    for ep in report["per_episode"]:
        obs, _ = env.reset(seed=ep["seed"])
        policy.reset()
        rewards = []
        for _ in range(400):
            obs, reward, terminated, truncated, _ = env.step(policy.act(obs))
            rewards.append(reward)
            if terminated or truncated:
                break
        assert max(rewards) == ep["max_reward"], (ep, rewards[-5:])
        assert len(rewards) == ep["steps"], ep
    env.close()


def test_vector_env_steps_like_single_envs_and_autoresets():
    n = 2
    envs = gymnasium.make_vec(IDS[1], num_envs=n, vectorization_mode="vector_entry_point", obs_type="pixels_agent_pos",
                              observation_width=128, observation_height=96, render_quality="fast", max_episode_steps=3)
    assert envs.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    assert envs.observation_space["pixels"]["top"].shape == (n, 96, 128, 3)
    obs, _ = envs.reset(seed=40)
    singles = [gymnasium.make(IDS[1], obs_type="pixels_agent_pos", observation_width=128, observation_height=96,
                              render_quality="fast") for _ in range(n)]
    single_obs = [e.reset(seed=40 + i)[0] for i, e in enumerate(singles)]
    rng = np.random.default_rng(0)
    for t in range(3):
        actions = (obs["agent_pos"] + rng.normal(0, 0.01, (n, 14))).astype(np.float32)
        obs, rewards, terminated, truncated, infos = envs.step(actions)
        for i, e in enumerate(singles):
            o, r, term, trunc, _ = e.step(actions[i])
            np.testing.assert_array_equal(obs["agent_pos"][i], o["agent_pos"])
            np.testing.assert_array_equal(obs["pixels"]["top"][i], o["pixels"]["top"])
            assert rewards[i] == r and terminated[i] == term
    assert truncated.all(), "max_episode_steps=3 cuts both episodes at step 3"
    # The next step resets them (next-step autoreset): zero reward, a new episode.
    obs, rewards, terminated, truncated, _ = envs.step(np.zeros((n, 14), dtype=np.float32))
    assert (rewards == 0).all() and not terminated.any() and not truncated.any()
    for e in singles:
        e.close()
    envs.close()
