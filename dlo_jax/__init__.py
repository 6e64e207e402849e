"""dlo_jax: shape control of deformable linear objects, end to end in JAX.

simulate (MuJoCo / MJX) -> learn (Flax biLSTM) -> control (MPPI) -> evaluate.
"""
import os as _os

# Small CPU programs (the tests, the CPU demo) run ~300x faster without XLA's CPU
# fusion emitters (jax 0.10, measured on an 8-capsule mjx.kinematics). GPU code is
# unaffected. Set before JAX starts its backend; a user's own XLA_FLAGS are kept.
if "xla_cpu_use_fusion_emitters" not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "")
                                + " --xla_cpu_use_fusion_emitters=false").strip()

from dlo_jax.data.store import Dataset, DatasetError, load_dataset  # noqa: E402
from dlo_jax.config import ConfigError  # noqa: E402

__version__ = "0.1.0"
__all__ = ["load_dataset", "Dataset", "DatasetError", "ConfigError"]
