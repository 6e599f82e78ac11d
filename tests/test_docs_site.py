"""The docs site (mkdocs.yml, docs/) and the README's links.

- `mkdocs build --strict` of the site passes: a link to a missing page or anchor fails it
  (mkdocs.yml's `validation` makes each a warning, --strict makes a warning fatal); and a copy
  of the docs with a broken link and a broken anchor fails, so the check can fail;
- every relative link in README.md (`](path)`, `](path#anchor)`, pictures too) points at a file
  that exists, and an anchor at a heading of that file;
- every page in docs/ is in the nav, and every page the nav names exists.
"""

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
MKDOCS_YML = ROOT / "mkdocs.yml"

HAVE_MKDOCS = all(importlib.util.find_spec(m) is not None for m in ("mkdocs", "material"))
needs_mkdocs = pytest.mark.skipif(
    not HAVE_MKDOCS,
    reason="mkdocs / mkdocs-material not installed: pip install 'mkdocs>=1.6,<1.7' 'mkdocs-material>=9.5,<10'",
)

LINK = re.compile(r"\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def _mkdocs_build(config: Path, site_dir: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")  # material's banner about its successor
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(config), "--site-dir", str(site_dir)],
        cwd=config.parent, env=env, capture_output=True, text=True, timeout=300,
    )


def _load_mkdocs_yml(path: Path) -> dict:
    class Loader(yaml.SafeLoader):
        pass

    # mkdocs.yml names a Python function (`!!python/name:…`, the mermaid fence): read it as its name
    Loader.add_multi_constructor("tag:yaml.org,2002:python/name:", lambda loader, suffix, node: suffix)
    return yaml.load(path.read_text(encoding="utf-8"), Loader=Loader)


def _nav_pages(nav) -> list[str]:
    pages = []
    if isinstance(nav, str):
        pages.append(nav)
    elif isinstance(nav, list):
        for item in nav:
            pages += _nav_pages(item)
    elif isinstance(nav, dict):
        for value in nav.values():
            pages += _nav_pages(value)
    return pages


def _slug(heading: str) -> str:
    """A heading's anchor as mkdocs (toc's default slugify) and GitHub make it, for plain headings."""
    text = re.sub(r"[`*_]", "", heading).strip().lower()
    text = re.sub(r"[^\w\s-]", "", text)
    return re.sub(r"\s+", "-", text)


def _anchors(md: Path) -> set[str]:
    text = md.read_text(encoding="utf-8")
    text = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)  # no headings inside code blocks
    anchors = {_slug(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*#*\s*$", text, re.M)}
    anchors |= set(re.findall(r"""<a\s+(?:id|name)=["']([^"']+)["']""", text))
    return anchors


@pytest.mark.slow
@needs_mkdocs
def test_site_builds_strict(tmp_path):
    result = _mkdocs_build(MKDOCS_YML, tmp_path / "site")
    assert result.returncode == 0, f"mkdocs build --strict failed:\n{result.stdout}\n{result.stderr}"
    assert (tmp_path / "site" / "index.html").is_file()
    for page in sorted(DOCS.glob("*.md")):
        built = tmp_path / "site" / f"{page.stem}.html"  # use_directory_urls: false
        assert built.is_file(), f"{page.name} was not built ({built})"


@pytest.mark.slow
@needs_mkdocs
def test_a_broken_link_or_anchor_fails_the_build(tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(DOCS, copy / "docs")
    shutil.copy(MKDOCS_YML, copy / "mkdocs.yml")
    page = copy / "docs" / "running.md"
    page.write_text(
        page.read_text(encoding="utf-8")
        + "\nSee [a page that is not there](no_such_page.md) and [an anchor that is not there](tasks.md#no-such-heading).\n",
        encoding="utf-8",
    )
    result = _mkdocs_build(copy / "mkdocs.yml", tmp_path / "site")
    out = result.stdout + result.stderr
    assert result.returncode != 0, f"a broken link did not fail mkdocs build --strict:\n{out}"
    assert "no_such_page.md" in out, out
    assert "no-such-heading" in out, out


def test_readme_links_resolve():
    readme = ROOT / "README.md"
    text = readme.read_text(encoding="utf-8")
    links = LINK.findall(text)
    assert links, "no links found in README.md"
    bad = []
    for link in links:
        if re.match(r"^(https?:|mailto:)", link):
            continue
        path, _, anchor = link.partition("#")
        target = (readme.parent / path).resolve() if path else readme
        if not target.exists():
            bad.append(f"{link}: no file {target.relative_to(ROOT) if target.is_relative_to(ROOT) else target}")
        elif anchor and target.suffix == ".md" and anchor not in _anchors(target):
            bad.append(f"{link}: no heading with anchor #{anchor} in {target.relative_to(ROOT)}")
    assert not bad, "README.md links that do not resolve:\n" + "\n".join(bad)


def test_every_docs_page_is_in_the_nav():
    config = _load_mkdocs_yml(MKDOCS_YML)
    assert config.get("docs_dir", "docs") == "docs"
    nav = set(_nav_pages(config.get("nav")))
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")}
    assert not pages - nav, f"pages in docs/ missing from mkdocs.yml's nav: {sorted(pages - nav)}"
    assert not nav - pages, f"pages in mkdocs.yml's nav missing from docs/: {sorted(nav - pages)}"
