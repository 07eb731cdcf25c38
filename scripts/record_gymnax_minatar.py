#!/usr/bin/env python3
"""Records gymnax 0.0.6's MinAtar under a uniformly random policy: mean and variance of the
episode return and length of each registered game, the fixture that
`crates/envs/tests/minatar_gymnax.rs` holds isorl's `<Game>-MinAtar` ids to.

gymnax (with JAX) is too heavy to install in CI, so this script is run by hand and its
output committed:

    python3 -m venv /tmp/gx && /tmp/gx/bin/pip install gymnax==0.0.6 "jax[cpu]==0.4.30" \
        flax==0.8.5 chex==0.1.86 "numpy<2" six
    /tmp/gx/bin/python scripts/record_gymnax_minatar.py \
        > crates/envs/tests/fixtures/gymnax-0.0.6-minatar-random.json

Unbiased episode sample: each of `--envs` parallel environments contributes its first
`episodes / envs` complete episodes (taking the first N episodes to finish across all of them
would favour short ones). Actions are uniform over each game's action space (gymnax's
minimal action set), as isorl's test draws them. gymnax 0.0.6 does not register Seaquest.
"""
import argparse
import importlib.metadata
import json
import math

import gymnax
import jax
import jax.numpy as jnp
import numpy as np

GAMES = ["Asterix-MinAtar", "Breakout-MinAtar", "Freeway-MinAtar", "SpaceInvaders-MinAtar"]


def random_episodes(env_id, episodes, n_envs, seed, chunk):
    env, params = gymnax.make(env_id)
    n_actions = env.action_space(params).n

    def step(carry, key):
        state, ret, length = carry
        k_act, k_step = jax.random.split(key)
        actions = jax.random.randint(k_act, (n_envs,), 0, n_actions)
        _, state, reward, done, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k_step, n_envs), state, actions, params
        )
        ret, length = ret + reward, length + 1
        out = (done, ret, length)
        return (state, jnp.where(done, 0.0, ret), jnp.where(done, 0, length)), out

    @jax.jit
    def run(carry, key):
        return jax.lax.scan(step, carry, jax.random.split(key, chunk))

    key = jax.random.PRNGKey(seed)
    key, k_reset = jax.random.split(key)
    _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, n_envs), params)
    carry = (state, jnp.zeros(n_envs), jnp.zeros(n_envs, dtype=jnp.int32))
    per_env = math.ceil(episodes / n_envs)
    returns = [[] for _ in range(n_envs)]
    lengths = [[] for _ in range(n_envs)]
    while min(len(r) for r in returns) < per_env:
        key, k = jax.random.split(key)
        carry, (done, ret, length) = run(carry, k)
        done, ret, length = np.asarray(done), np.asarray(ret), np.asarray(length)
        for t, i in zip(*np.nonzero(done)):
            if len(returns[i]) < per_env:
                returns[i].append(float(ret[t, i]))
                lengths[i].append(int(length[t, i]))
    r = np.array([x for env_r in returns for x in env_r])
    l = np.array([x for env_l in lengths for x in env_l], dtype=float)
    return {
        "episodes": len(r),
        "return_mean": r.mean(),
        "return_var": r.var(ddof=1),
        "length_mean": l.mean(),
        "length_var": l.var(ddof=1),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4096)
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chunk", type=int, default=1000, help="steps per jitted scan")
    args = ap.parse_args()
    out = {
        "source": "gymnax %s, jax %s, uniformly random actions, scripts/record_gymnax_minatar.py"
        % (importlib.metadata.version("gymnax"), jax.__version__),
        "seed": args.seed,
        "envs": args.envs,
        "games": {g: random_episodes(g, args.episodes, args.envs, args.seed, args.chunk) for g in GAMES},
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
