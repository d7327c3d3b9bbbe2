"""The documentation: README.md and docs/*.md. Every generated block equals its source (a report's
file or, for the protocol table, protocol.table_markdown()), every page is reachable from the
README, every relative link and image resolves, and the README stays short (issue 24)."""
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hpcjax.report import readme, summary

ROOT = Path(__file__).resolve().parents[1]
PAGES = readme.pages(ROOT)
DOCS = sorted((ROOT / "docs").glob("*.md"))


def test_every_generated_block_equals_its_source():
    seen = set()
    for page in PAGES:
        for key, content in readme.blocks(page.read_text()):
            assert content == readme.source(ROOT, key), (
                f"{page.relative_to(ROOT)}: block {key} is stale; run python -m hpcjax.report.readme")
            seen.add(key)
    # every report's markdown and the protocol table are on some page
    shipped = {p.relative_to(ROOT).as_posix() for p in (ROOT / "docs" / "results").glob("*.md")}
    assert shipped | set(readme.SOURCES) <= seen, sorted(shipped | set(readme.SOURCES) - seen)


def test_the_readme_table_is_the_study_jsons_summarised():
    md = summary.render(summary.load(ROOT / "docs" / "results"))
    assert (ROOT / "docs" / "results" / "summary.md").read_text() == md  # python -m hpcjax.report.summary
    assert readme.holders(ROOT, "docs/results/summary.md") == [ROOT / "README.md"]
    for link in summary.PAGES.values():
        assert f"]({link})" in md and (ROOT / link).is_file()


def test_readme_is_short_and_links_every_docs_page():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    assert DOCS, "no docs pages"
    for page in DOCS:
        assert f"](docs/{page.name})" in text, f"README does not link docs/{page.name}"
    assert "](ARCHITECTURE.md)" in text
    # the two commands: the tested set, and both test tiers
    assert 'pip install -e ".[test]" -c requirements-lock.txt && hpcjax reproduce --quick' in text
    assert "python3 -m pytest -q\n" in text and 'python3 -m pytest -q -m "not slow"' in text


def _targets(text: str) -> list[str]:
    """The relative targets of a page's links and images, code left out."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    text = re.sub(r"`[^`\n]*`", "", text)
    found = re.findall(r"\]\(([^)\s]+)\)", text) + re.findall(r"""(?:src|href)=["']([^"']+)["']""", text)
    return [t.split("#")[0] for t in found if not re.match(r"[a-z]+:", t) and not t.startswith("#")]


def test_every_relative_link_and_image_resolves():
    for page in PAGES:
        for target in _targets(page.read_text()):
            assert (page.parent / target).exists(), f"{page.relative_to(ROOT)}: {target} does not exist"


def test_link_check_sees_links_images_and_skips_code():
    text = "see [a](docs/a.md#x) ![f](fig.png) <img src=\"g.gif\"> [w](https://x.org) `[c](no.md)`\n```\n[d](no2.md)\n```\n"
    assert _targets(text) == ["docs/a.md", "fig.png", "g.gif"]


def test_fill_docs_follows_a_block_to_its_page_and_names_a_missing_one(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "README.md").write_text("# r\n")
    page = tmp_path / "docs" / "p.md"
    page.write_text("a\n" + readme.block("docs/results/x.md", "old\n") + "\nb\n")
    assert readme.fill_docs(tmp_path, "docs/results/x.md", "new\n") == [page]
    assert page.read_text() == "a\n" + readme.block("docs/results/x.md", "new\n") + "\nb\n"
    with pytest.raises(ValueError, match="docs/results/y.md"):
        readme.fill_docs(tmp_path, "docs/results/y.md", "z\n")
    with pytest.raises(ValueError, match="no such file"):
        readme.source(tmp_path, "docs/results/y.md")
    with pytest.raises(ValueError, match="has no"):
        readme.blocks("<!-- generated: k -->\nno end\n")


def test_refresh_sets_every_block_to_its_source(tmp_path):
    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "docs" / "results" / "x.md").write_text("fresh\n")
    key = "hpcjax.train.protocol.table_markdown()"
    page = tmp_path / "docs" / "p.md"
    page.write_text(readme.block("docs/results/x.md", "stale\n") + "\n" + readme.block(key, "stale\n") + "\n")
    assert readme.refresh(tmp_path) == [page]
    assert dict(readme.blocks(page.read_text())) == {"docs/results/x.md": "fresh\n", key: readme.source(tmp_path, key)}
    assert readme.refresh(tmp_path) == []


@pytest.mark.slow
def test_readme_python_example_runs(tmp_path):
    """The README's Python example, run as a newcomer would from a checkout (compiles two programs)."""
    code = re.search(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S).group(1)
    (tmp_path / "experiments").mkdir()
    shutil.copy(ROOT / "experiments" / "quick_impedances.csv", tmp_path / "experiments")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)},
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "[ True  True  True]" in r.stdout
    assert (tmp_path / "runs" / "demo" / "summary.json").is_file()
