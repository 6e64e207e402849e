"""Stages behind ``python -m dlo_jax.main``: plain dicts in, ``<stage>.json`` out.

Hydra stays in ``main.py``; everything here takes the resolved config as a plain dict,
turns it into frozen dataclasses (validating every value first) and runs one stage.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from dlo_jax.config import ConfigError, DatasetConfig, SimConfig

STAGES = ("generate",)


def parse(raw: dict) -> dict:
    """Validates the whole config before any work; raises ConfigError naming the key."""
    known = {"stage", "sim", "dataset", "seed_everything"}
    for k in raw:
        if k not in known:
            raise ConfigError(f"{k}={raw[k]!r}: unknown top-level key (known: {sorted(known)})")
    stage = raw.get("stage", "generate")
    if stage not in STAGES:
        raise ConfigError(f"stage={stage!r}: allowed: {', '.join(STAGES)}")
    sim = SimConfig.from_dict(raw.get("sim"))
    ds = DatasetConfig.from_dict(raw.get("dataset"), sim)
    return {"stage": stage, "sim": sim, "dataset": ds}


def enable_compilation_cache(cache_dir: str) -> None:
    import jax

    path = Path(cache_dir).expanduser() / "jax"
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def run(raw: dict, run_dir: str | Path) -> dict:
    cfg = parse(raw)
    run_dir = Path(run_dir)
    enable_compilation_cache(cfg["dataset"].cache_dir)
    t0 = time.perf_counter()
    if cfg["stage"] == "generate":
        from dlo_jax.data.generate import generate

        figures = generate(cfg["sim"], cfg["dataset"])
    figures["wall_s"] = time.perf_counter() - t0
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / f"{cfg['stage']}.json").write_text(json.dumps(figures, indent=1))
    _print_summary(cfg["stage"], figures)
    return figures


def _print_summary(stage: str, figures: dict) -> None:
    if stage == "generate":
        print(f"dataset: {figures['dataset_dir']}"
              f"{' (reused from cache)' if figures['reused'] else ''}\n"
              f"  trajectories {figures['n_trajectories']}, rejected {figures['n_rejected']} "
              f"{figures['rejected']}\n"
              f"  backend {figures['backend']}, model {figures['model']}, "
              f"{figures['steps_per_second']:.3g} cable steps/s")
