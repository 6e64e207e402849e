"""The import graph reads as the data flow: the layer contract in pyproject.toml holds
(import-linter), and no module hides an import of the package inside a function (the
way circles were dodged before)."""
from __future__ import annotations

import ast

from importlinter import cli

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
