"""dlo_jax: shape control of deformable linear objects, end to end in JAX.

simulate (MuJoCo / MJX) -> learn (Flax biLSTM) -> control (MPPI) -> evaluate.
"""
import os as _os



def _cpu_xla_flags() -> None:
    """Small CPU programs (the tests, the CPU demo) ran ~300x faster without XLA's CPU
    fusion emitters (jaxlib 0.10, an 8-capsule mjx.kinematics). jaxlib 0.11 no longer
    knows the flag and aborts on it, so it is set for 0.10 only, before JAX starts its
    backend; a user's own XLA_FLAGS are kept."""
    import importlib.metadata as md

    try:
        major, minor = (int(x) for x in md.version("jaxlib").split(".")[:2])
    except Exception:
        return
    flags = _os.environ.get("XLA_FLAGS", "")
    if (major, minor) < (0, 11) and "xla_cpu_use_fusion_emitters" not in flags:
        _os.environ["XLA_FLAGS"] = (flags + " --xla_cpu_use_fusion_emitters=false").strip()


_cpu_xla_flags()

from dlo_jax.data.store import Dataset, DatasetError, load_dataset  # noqa: E402
from dlo_jax.config import ConfigError  # noqa: E402

__version__ = "0.1.0"
__all__ = ["load_dataset", "Dataset", "DatasetError", "ConfigError", "load_model",
           "load_pretrained"]


def load_model(path):
    """A trained model directory -> LoadedModel (see ``dlo_jax.model.train.load_model``)."""
    from dlo_jax.model.train import load_model as _load

    return _load(path)


def load_pretrained(name: str = "bilstm_paper"):
    """The model shipped in ``dlo_jax/pretrained/`` -> LoadedModel, no Hydra needed."""
    from dlo_jax.model.pretrained import load_pretrained as _load

    return _load(name)
