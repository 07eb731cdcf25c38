#!/usr/bin/env python3
"""Runs purejaxql's PQN trainer — `purejaxql/pqn_minatar.py` with its
`config/alg/pqn_minatar.yaml`, or with `--alg pqn_cartpole` `pqn_gymnax.py` with
`pqn_cartpole.yaml` — for a given number of steps and prints one JSON line: compile time, run
time, steps per second and the training episode returns at the end: the reference side of the
pqn-minatar and pqn-cartpole comparisons in docs/results.

Needs a purejaxql checkout and a Python with its packages (gymnax 0.0.6, jax on CPU, flax,
optax, chex, hydra-core, omegaconf, wandb). Set-up used for docs/results:

    python3 -m venv /tmp/gx && /tmp/gx/bin/pip install gymnax==0.0.6 "jax[cpu]==0.4.30" \
        flax==0.8.5 optax==0.2.3 chex==0.1.86 "numpy<2" six hydra-core omegaconf wandb
    /tmp/gx/bin/python scripts/purejaxql_pqn.py --purejaxql PATH --env Breakout-MinAtar

Test evaluation is off (TEST_DURING_TRAINING False) and wandb disabled; everything else is
the yaml's.
"""
import argparse
import json
import os
import sys
import time


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--purejaxql", required=True, help="root of a purejaxql checkout")
    ap.add_argument("--env", default="Breakout-MinAtar")
    ap.add_argument(
        "--alg",
        default="pqn_minatar",
        choices=["pqn_minatar", "pqn_cartpole"],
        help="purejaxql's config (pqn_cartpole runs pqn_gymnax.py)",
    )
    ap.add_argument("--steps", type=float, default=1e6)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    sys.path.insert(0, args.purejaxql)
    import jax
    import numpy as np
    import importlib

    from omegaconf import OmegaConf

    module = "pqn_minatar" if args.alg == "pqn_minatar" else "pqn_gymnax"
    make_train = importlib.import_module(f"purejaxql.{module}").make_train
    # OmegaConf, as hydra reads it (it takes "1e7" for a number, YAML 1.1 loaders do not).
    yaml_path = os.path.join(args.purejaxql, f"purejaxql/config/alg/{args.alg}.yaml")
    config = OmegaConf.to_container(OmegaConf.load(yaml_path))
    config.update(
        ENV_NAME=args.env if args.alg == "pqn_minatar" else config["ENV_NAME"],
        TOTAL_TIMESTEPS=args.steps,
        TEST_DURING_TRAINING=False,
        WANDB_MODE="disabled",
        SEED=args.seed,
    )
    rng = jax.random.PRNGKey(args.seed)
    t0 = time.time()
    train = jax.jit(make_train(config)).lower(rng).compile()
    compile_s = time.time() - t0
    t0 = time.time()
    out = jax.block_until_ready(train(rng))
    run_s = time.time() - t0
    m = out["metrics"]
    steps = int(np.asarray(m["env_step"])[-1])
    returns = np.asarray(m["returned_episode_returns"])
    tail = max(1, len(returns) // 10)
    print(
        json.dumps(
            {
                "env": config["ENV_NAME"],
                "steps": steps,
                "seed": args.seed,
                "compile_s": round(compile_s, 1),
                "run_s": round(run_s, 1),
                "steps_per_s": round(steps / run_s),
                "final_return_last10pct_updates": float(returns[-tail:].mean()),
                "jax": jax.__version__,
                "devices": str(jax.devices()),
            }
        )
    )


if __name__ == "__main__":
    main()
