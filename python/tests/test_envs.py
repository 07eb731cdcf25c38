"""The Rust environments through Gymnasium's API."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import isorl


def test_every_env_id_passes_gymnasiums_checker():
    ids = isorl.env_ids()
    assert "Breakout-MinAtar" in ids and "CartPole-v1" in ids
    for env_id in ids:
        check_env(isorl.make(env_id), skip_render_check=True)
        # Registered under isorl/, through gymnasium.make's own wrappers.
        env = gymnasium.make(isorl.gymnasium_id(env_id))
        obs, _ = env.reset(seed=1)
        assert obs in env.observation_space, env_id
        env.close()


def test_the_vector_env_declares_its_spaces_and_same_step_autoreset():
    envs = gymnasium.make_vec("isorl/CartPole-v1", num_envs=8)
    assert isinstance(envs.unwrapped, isorl.IsorlVectorEnv)
    assert envs.num_envs == 8
    assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert envs.single_action_space == gymnasium.spaces.Discrete(2)
    assert envs.observation_space.shape == (8, 4)
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (8, 4) and obs.dtype == np.float32
    assert obs in envs.observation_space


def run_random(env_id, n, seed, steps):
    """(observations, rewards, terminated, truncated, final observations) of `steps` random
    steps of make_vec, and the same of n single environments stepped one by one (each reset
    with seed + i, then without a seed after each episode)."""
    rng = np.random.default_rng(seed)
    envs = isorl.make_vec(env_id, n)
    singles = [isorl.make(env_id) for _ in range(n)]
    vec_obs, _ = envs.reset(seed=seed)
    single_obs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(vec_obs, single_obs)
    k = envs.single_action_space.n
    returns = np.zeros(n)
    vec_episodes, single_episodes = [], []
    lengths = np.zeros(n, dtype=int)
    for _ in range(steps):
        actions = rng.integers(0, k, size=n)
        obs, rewards, term, trunc, info = envs.step(actions)
        vec_episodes.extend(envs.episodes())
        for i, env in enumerate(singles):
            o, r, te, tr, _ = env.step(actions[i])
            returns[i] += r
            lengths[i] += 1
            assert rewards[i] == np.float32(r) and term[i] == te and trunc[i] == tr
            if te or tr:
                np.testing.assert_array_equal(info["final_obs"][i], o)
                assert info["_final_obs"][i] and info["_final_info"][i]
                single_episodes.append((i, returns[i], lengths[i]))
                returns[i], lengths[i] = 0.0, 0
                o, _ = env.reset()
            else:
                assert "_final_obs" not in info or not info["_final_obs"][i]
            np.testing.assert_array_equal(obs[i], o)
    return vec_episodes, single_episodes


@pytest.mark.parametrize("env_id", ["Breakout-MinAtar", "CartPole-v1", "Asterix-MinAtar"])
def test_make_vec_episodes_equal_the_single_rust_envs(env_id):
    vec_episodes, single_episodes = run_random(env_id, 4, 11, 600)
    assert len(single_episodes) >= 3, single_episodes
    key = lambda e: (e[0], e[2])  # noqa: E731
    assert sorted(vec_episodes, key=key) == sorted(
        [(i, float(r), int(l)) for i, r, l in single_episodes], key=key
    )


def test_bad_ids_and_actions_raise_value_errors_with_the_messages():
    with pytest.raises(ValueError, match="CartPole-v1"):
        isorl.make("CartPol-v1")
    env = isorl.make("CartPole-v1", seed=0)
    with pytest.raises(ValueError, match="0 … 1|action"):
        env.step(5)
    with pytest.raises(ValueError):
        env.step(-1)
    envs = isorl.make_vec("Breakout-MinAtar", 2, seed=0)
    with pytest.raises(ValueError, match="shape"):
        envs.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match="each must be in"):
        envs.step(np.array([0, 9]))
    with pytest.raises(ValueError, match="num_envs"):
        isorl.make_vec("Breakout-MinAtar", 0)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-3)
    with pytest.raises(ValueError, match="picture"):
        isorl.make("CartPole-v1", render_mode="rgb_array")


def test_a_rust_panic_arrives_as_a_python_exception():
    from isorl import _isorl

    with pytest.raises(BaseException) as caught:
        _isorl._panic_for_tests()
    assert type(caught.value).__name__ == "PanicException"
    assert "provoked" in str(caught.value)
    # The interpreter goes on.
    assert isorl.make("CartPole-v1", seed=0).reset(seed=0)[0].shape == (4,)


def test_the_step_info_is_what_gymnasiums_add_info_builds():
    envs = isorl.make_vec("Breakout-MinAtar", 16, seed=2)
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(60):
        _, _, term, trunc, info = envs.step(rng.integers(0, 3, size=16))
        ended = np.flatnonzero(term | trunc)
        if len(ended) == 0:
            assert info == {}
            continue
        want: dict = {}
        for i in ended:
            want = envs._add_info(want, {"final_obs": info["final_obs"][i], "final_info": {}}, int(i))
        assert want.keys() == info.keys()
        for key in ("_final_obs", "_final_info"):
            np.testing.assert_array_equal(want[key], info[key])
        assert want["final_info"] == info["final_info"] == {}
        for i in range(16):
            assert (info["final_obs"][i] is None) == (i not in ended)
        checked += 1
    assert checked > 5
