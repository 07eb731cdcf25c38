"""isorl from Python: the Rust environments as Gymnasium environments, and SIGReg with the
representation-collapse diagnostics on NumPy arrays.

    import isorl, gymnasium
    env = isorl.make("Breakout-MinAtar", seed=0)          # a gymnasium.Env
    envs = isorl.make_vec("CartPole-v1", 8, seed=0)        # a gymnasium.vector.VectorEnv
    gymnasium.make("isorl/Breakout-MinAtar")               # every id is registered under isorl/
    isorl.sigreg(z)                                        # z: (n, d) float32 / float64
    isorl.diagnose(z)                                      # as `isorl diagnose --json`
"""

from ._envs import IsorlEnv, IsorlVectorEnv, env_ids, gymnasium_id, make, make_vec
from ._tools import diagnose, sigreg, sigreg_grad

__all__ = [
    "IsorlEnv",
    "IsorlVectorEnv",
    "diagnose",
    "env_ids",
    "gymnasium_id",
    "make",
    "make_vec",
    "sigreg",
    "sigreg_grad",
]
__version__ = "0.1.0"

from ._envs import _register

_register()
del _register
