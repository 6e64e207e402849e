"""dlo_jax: shape control of deformable linear objects, end to end in JAX.

simulate (MuJoCo / MJX) -> learn (Flax biLSTM) -> control (MPPI) -> evaluate.
"""
import os as _os


def _cpu_xla_flags() -> None:
    """XLA CPU flags for jaxlib 0.10, set before JAX starts its backend (a user's own
    XLA_FLAGS win; jaxlib 0.11 aborts on flags it does not know, so 0.10 only):

    * no fusion emitters: small CPU programs (the tests, the CPU demo) run two orders of
      magnitude faster without them (benchmarks/RESULTS.md, "XLA CPU flags");
    * no concurrency-optimized scheduler: with it, vmapped programs of nested while loops
      (the closed loop with the simulator as MPPI's model: H 5 x 10 model steps x 20
      physics steps per sample) compiled and then waited forever at 0 % CPU on 2 cores;
      without it they run.
    """
    import importlib.metadata as md

    try:
        major, minor = (int(x) for x in md.version("jaxlib").split(".")[:2])
    except Exception:
        return
    if (major, minor) >= (0, 11):
        return
    flags = _os.environ.get("XLA_FLAGS", "")
    for name, value in (("xla_cpu_use_fusion_emitters", "false"),
                        ("xla_cpu_enable_concurrency_optimized_scheduler", "false")):
        if name not in flags:
            flags = f"{flags} --{name}={value}".strip()
    _os.environ["XLA_FLAGS"] = flags


_cpu_xla_flags()

from dlo_jax.config import ConfigError, controller_preset, controller_presets  # noqa: E402
from dlo_jax.control.generic import MPPIConfig, make_generic_mppi  # noqa: E402
from dlo_jax.control.interpolate import TargetInterpolator, interpolate  # noqa: E402
from dlo_jax.controller import InputError, ShapeController  # noqa: E402
from dlo_jax.data.store import Dataset, DatasetError, load_dataset  # noqa: E402
from dlo_jax.model.pretrained import load_pretrained  # noqa: E402
from dlo_jax.model.train import load_model  # noqa: E402

__version__ = "0.1.0"
__all__ = ["load_dataset", "Dataset", "DatasetError", "ConfigError", "load_model",
           "load_pretrained", "ShapeController", "InputError", "controller_preset",
           "controller_presets", "TargetInterpolator", "interpolate", "make_generic_mppi",
           "MPPIConfig"]
