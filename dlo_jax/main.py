"""Command line: ``python -m dlo_jax.main +experiment=NAME [key=value ...]``.

The only module that imports Hydra. It resolves the composed config into a plain dict
and hands it to ``dlo_jax.pipeline``; a bad value, or a dataset or checkpoint that is
missing, corrupt or of another config, ends the run with one line naming the key or file
and exit status 2.
"""
from __future__ import annotations

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from dlo_jax.config import ConfigError


@hydra.main(version_base=None, config_path="conf", config_name="config")
def main(cfg: DictConfig):
    from dlo_jax import pipeline
    from dlo_jax.data.store import DatasetError
    from dlo_jax.model.checkpoint import CheckpointError

    import logging

    # Orbax and JAX log every checkpoint operation at INFO; keep the run log readable
    for name in ("absl", "jax._src.xla_bridge", "orbax", "matplotlib"):
        logging.getLogger(name).setLevel(logging.WARNING)
    raw = OmegaConf.to_container(cfg, resolve=True)
    _one_gpu_per_job()
    out = HydraConfig.get().runtime.output_dir
    try:
        figures = pipeline.run(raw, out)  # validates everything before any work
    except (ConfigError, DatasetError, CheckpointError) as e:
        _remove_fresh_run_dir(out)  # a run rejected before it wrote anything leaves nothing
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    # sweepers minimise the returned value
    return figures.get("val_loss")


def _one_gpu_per_job() -> None:
    """``DLO_JAX_GPUS=0,1,2,3`` with a parallel multirun (hydra/launcher=local_gpus): job k
    sees only GPU k mod 4. A joblib worker keeps the GPU of its first job (JAX starts once
    per process), so with n_jobs = number of GPUs every worker holds its own."""
    import os

    gpus = os.environ.get("DLO_JAX_GPUS")
    if not gpus or "CUDA_VISIBLE_DEVICES" in os.environ:
        return
    try:
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():
            return
    except (ImportError, AttributeError):
        pass
    ids = [g.strip() for g in gpus.split(",") if g.strip()]
    num = HydraConfig.get().job.get("num") or 0
    os.environ["CUDA_VISIBLE_DEVICES"] = ids[int(num) % len(ids)]


def _remove_fresh_run_dir(path) -> None:
    """Hydra made ``path`` (its .hydra/ and main.log) before calling us; if that is all it
    holds, this run created it, and a run rejected before any work removes it again."""
    import shutil
    from pathlib import Path

    p = Path(path)
    if p.is_dir() and {c.name for c in p.iterdir()} <= {".hydra", "main.log"}:
        shutil.rmtree(p, ignore_errors=True)


if __name__ == "__main__":
    main()
