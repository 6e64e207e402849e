"""The notebooks: committed with the outputs of their real defaults, and runnable top to
bottom (nbclient, a fresh kernel) on their tiny sizes (``DLO_JAX_NOTEBOOK_TINY=1``)."""
import json
import math
from pathlib import Path

import pytest

from tests.conftest import ROOT

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
MAX_BYTES = 300_000  # committed figures are modest-dpi PNGs


def _outputs(nb):
    return [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]


def _text(nb) -> str:
    return "".join(o.get("text", "") for o in _outputs(nb) if o.get("output_type") == "stream")


def _check(nb) -> dict:
    """The ``check: {...}`` line every notebook's last cell prints (its final figures)."""
    lines = [line for line in _text(nb).splitlines() if line.startswith("check: ")]
    assert lines, "no 'check:' line in the outputs"
    return json.loads(lines[-1][len("check: "):])


def _finite(x) -> bool:
    if isinstance(x, dict):
        return all(_finite(v) for v in x.values())
    if isinstance(x, (list, tuple)):
        return all(_finite(v) for v in x)
    return not isinstance(x, float) or math.isfinite(x)


def test_committed_notebooks_have_outputs_of_their_real_defaults():
    import nbformat

    assert [p.name[:2] for p in NOTEBOOKS] == ["01", "02", "03", "04", "05"]
    for p in NOTEBOOKS:
        assert p.stat().st_size <= MAX_BYTES, f"{p.name}: {p.stat().st_size} bytes"
        nb = nbformat.read(p, as_version=4)
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert "parameters" in code[0].metadata.get("tags", []), f"{p.name}: first cell is not the parameters"
        assert all(c.get("execution_count") for c in code), f"{p.name}: a cell was not executed"
        outs = _outputs(nb)
        assert not [o for o in outs if o.get("output_type") == "error"], p.name
        assert any("image/png" in o.get("data", {}) for o in outs), f"{p.name}: no figure"
        # the run's config line: the real sizes, not the tests' tiny ones
        text = _text(nb)
        assert "config: TINY=False" in text, f"{p.name}: not executed with the real defaults"
        assert "50 capsules" in text and "dataset.name=tiny" not in text, p.name
        check = _check(nb)
        assert _finite(check) and check.get("finite", True) is not False, (p.name, check)


@pytest.fixture(scope="module")
def tiny_cache(tmp_path_factory):
    """One cache for the module: 01 generates the tiny dataset, 02 and 03 reuse it."""
    return tmp_path_factory.mktemp("notebook_cache")


@pytest.mark.timeout(600)
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_tiny(path: Path, tiny_cache, monkeypatch):
    import nbformat
    from nbclient import NotebookClient

    # the kernel inherits the environment: the parameter cell reads these
    monkeypatch.setenv("DLO_JAX_NOTEBOOK_TINY", "1")
    monkeypatch.setenv("DLO_JAX_NOTEBOOK_CACHE", str(tiny_cache))
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=500, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    errors = [o for o in _outputs(nb) if o.get("output_type") == "error"]
    assert not errors, errors[0].get("evalue")
    assert "config: TINY=True" in _text(nb)
    assert any("image/png" in o.get("data", {}) for o in _outputs(nb)), "no figure shown"
    check = _check(nb)
    assert _finite(check) and check.get("finite", True) is not False, check
    expected = {"01": lambda c: c["n_capsules"] == 50 and c["nodes"] == 10,
                "02": lambda c: "mlp_tracking" in c
                and all(v["e_shape_cm@H"] > 0 for v in c.values()),
                "03": lambda c: c["n_ranked"] == 2 and c["params"] == ["train.lr"],
                "04": lambda c: c["n_trials"] == 2 and c["n_capsules"] == 50,
                # the wire's four tasks on the tiny cable; against_prebend = the U mirrored
                "05": lambda c: c["n_setups"] == 4 and c["mirror_gap_mm"] < 1e-3}[path.name[:2]]
    assert expected(check), check
