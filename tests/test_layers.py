"""The import graph reads as the data flow: the layer contract in pyproject.toml holds
(import-linter), and no module hides an import of the package inside a function (the
way circles were dodged before); functions stay short and the configuration page names
every key."""
from __future__ import annotations

import ast
import dataclasses
import re
from pathlib import Path

from importlinter import cli

from dlo_jax import config as C

from tests.conftest import ROOT


def test_layer_contract_is_kept():
    assert cli.lint_imports(config_filename=str(ROOT / "pyproject.toml")) == 0


def test_package_imports_sit_at_module_top():
    hidden = []
    for path in sorted((ROOT / "dlo_jax").rglob("*.py")):
        for fn in ast.walk(ast.parse(path.read_text())):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                names = ([node.module or ""] if isinstance(node, ast.ImportFrom)
                         else [a.name for a in node.names] if isinstance(node, ast.Import) else [])
                if any(n == "dlo_jax" or n.startswith("dlo_jax.") for n in names):
                    hidden.append(f"{path.relative_to(ROOT)}:{node.lineno} in {fn.name}")
    assert not hidden, hidden


def _functions(path: Path):
    for fn in ast.walk(ast.parse(path.read_text())):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield fn.name, fn.end_lineno - fn.lineno + 1


def test_functions_and_config_modules_stay_small():
    """No package function over 80 lines (a factory composes named parts), no config
    module over 400 (issue 30)."""
    long = [f"{p.relative_to(ROOT)}:{name} ({n} lines)"
            for p in sorted((ROOT / "dlo_jax").rglob("*.py")) for name, n in _functions(p)
            if n > 80]
    assert not long, long
    big = [p.name for p in (ROOT / "dlo_jax" / "config").glob("*.py")
           if len(p.read_text().splitlines()) > 400]
    assert not big, big


def test_the_configuration_page_names_every_key():
    """docs/configuration.md's table names each dataclass field of its group (a nested
    config as ``group.*`` or by its own keys)."""
    rows = {line.split("|")[1].strip().strip("`"): line
            for line in (ROOT / "docs" / "configuration.md").read_text().splitlines()
            if line.startswith("| `")}
    groups = {"sim/": C.SimConfig, "sim/cable/": C.CableConfig, "dataset/": C.DatasetConfig,
              "model/": C.ModelConfig, "train/": C.TrainConfig,
              "controller/": C.ControllerConfig, "eval/": C.EvalConfig}
    missing = []
    for group, cls in groups.items():
        named = set(re.findall(r"`([a-z_0-9.*]+)`", rows[group]))
        prefixes = [w[:-1] for w in named if w.endswith("*")]
        nested = {"sim/": {"cable"}}.get(group, set())  # its own group row
        missing += [f"{group}{f.name}" for f in dataclasses.fields(cls)
                    if f.name not in named | nested
                    and not any(f.name.startswith(pre.rstrip(".")) for pre in prefixes)]
    obs = set(re.findall(r"`([a-z_0-9.*]+)`", rows["eval/"]))
    missing += [f"eval/observation.{f.name}" for f in dataclasses.fields(C.ObservationConfig)
                if f.name not in obs]
    assert not missing, missing
