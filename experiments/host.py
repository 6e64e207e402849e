"""The machine a benchmark ran on, as its JSON and RESULTS.md rows name it."""
from __future__ import annotations

import os
import platform
import subprocess

import jax


def cpu_model() -> str:
    """The host CPU's model name (lscpu), else what ``platform`` knows."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines()
                    if line.startswith("Model name"))
    except Exception:  # noqa: BLE001 - no lscpu, or no model line in it
        return platform.processor() or platform.machine()


def device_name() -> str:
    """JAX's first device: the GPU's kind, or ``CPU (N cores, model)``."""
    d = jax.devices()[0]
    if d.platform != "cpu":
        return getattr(d, "device_kind", str(d))
    return f"CPU ({os.cpu_count()} cores, {cpu_model()})"
