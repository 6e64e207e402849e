"""The README and docs/*.md: every relative link points to a file that exists (and, with a
#fragment, to one of its headings), and every +experiment=NAME the README names is a file
of dlo_jax/conf/experiment/."""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    return {_slug(m) for m in re.findall(r"^#+ (.+)$", text, re.M)}


def _links(page: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)  # code is not markdown
    return [u for u in LINK.findall(text) if not re.match(r"[a-z]+:", u)]  # relative only


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_resolve(page):
    bad = []
    for url in _links(page):
        path, _, frag = url.partition("#")
        target = (page.parent / path).resolve() if path else page
        if not target.exists():
            bad.append(url)
        elif frag and target.suffix == ".md" and frag not in _anchors(target):
            bad.append(url)
    assert not bad, f"{page.name}: broken links {bad}"


def test_link_checker_catches_a_broken_link(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("# Top\n[ok](p.md) [ok](#top) [web](https://x.org) [no](missing.md)"
                    " [no](#nothing)\n```\n[in code](gone.md)\n```\n")
    assert _links(page) == ["p.md", "#top", "missing.md", "#nothing"]
    assert _anchors(page) == {"top"}
    assert _slug("The CPU quickstart and the tests") == "the-cpu-quickstart-and-the-tests"
    assert _slug("Controller API (`experiments/bench_controller.py`)") == \
        "controller-api-experimentsbench_controllerpy"


def test_readme_experiments_exist():
    text = (ROOT / "README.md").read_text()
    named = set(re.findall(r"\+experiment=([a-z0-9_]+)", text))  # NAME: a placeholder
    shipped = {p.stem for p in (ROOT / "dlo_jax" / "conf" / "experiment").glob("*.yaml")}
    assert named, "the README names no experiment"
    assert named <= shipped, f"not in dlo_jax/conf/experiment/: {sorted(named - shipped)}"
    assert shipped <= named, f"not in the README's Experiments: {sorted(shipped - named)}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_repository_paths_named_in_the_docs_exist(page):
    """Paths written as code (`tests/sim/test_beam.py`, `experiments/bench_sim.py`, ...) name
    files of this repository: a moved file leaves no stale name behind."""
    named = re.findall(r"`((?:tests|experiments|dlo_jax|benchmarks|notebooks|docs)/[\w/.-]+"
                       r"\.(?:py|md|yaml|npz|ipynb|json))(?:::\w+)?`", page.read_text())
    missing = sorted({p for p in named if not (ROOT / p).exists()})
    assert not missing, f"{page.name}: no such file {missing}"
