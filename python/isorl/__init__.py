"""isorl from Python: the Rust environments as Gymnasium environments, and SIGReg with the
representation-collapse diagnostics on NumPy arrays.

    import isorl, gymnasium
    env = isorl.make("Breakout-MinAtar", seed=0)          # a gymnasium.Env
    envs = isorl.make_vec("CartPole-v1", 8, seed=0)        # a gymnasium.vector.VectorEnv
    gymnasium.make("isorl/Breakout-MinAtar")               # every id is registered under isorl/
    isorl.sigreg(z)                                        # z: (n, d) float32 / float64
    isorl.diagnose(z)                                      # as `isorl diagnose --json`
    run = isorl.train("pqn-cartpole", steps=50_000)       # as `isorl train`; a Run
    run.metrics["episodic_return"], run.summary["auc_return"]

`python -m isorl ...` runs the command line.
"""

from ._envs import IsorlEnv, IsorlVectorEnv, env_ids, gymnasium_id, make, make_vec
from ._runs import Run, evaluate, load_run, resume, train
from ._tools import diagnose, sigreg, sigreg_grad

__all__ = [
    "IsorlEnv",
    "IsorlVectorEnv",
    "Run",
    "diagnose",
    "env_ids",
    "evaluate",
    "gymnasium_id",
    "load_run",
    "make",
    "make_vec",
    "resume",
    "sigreg",
    "sigreg_grad",
    "train",
]
__version__ = "0.1.0"

from ._envs import _register

_register()
del _register
