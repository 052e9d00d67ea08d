"""The README stays a page for users: at most 12 KB, both test tiers named, every link resolving."""

import re

from conftest import REPO

README = REPO / "README.md"


def test_the_readme_is_at_most_12_kb():
    assert len(README.read_bytes()) <= 12 * 1024, "README.md is for users: move details into docs/"


def test_the_readme_names_the_fast_and_the_full_tier():
    text = README.read_text(encoding="utf-8")
    assert 'python -m pytest -q -m "not slow"' in text and "python -m pytest -q " in text


def test_every_relative_link_of_the_readme_and_docs_resolves():
    pages = [README, *sorted((REPO / "docs").rglob("*.md"))]
    broken = []
    for page in pages:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text(encoding="utf-8")):
            if "://" not in target and not (page.parent / target).exists():
                broken.append(f"{page.relative_to(REPO)}: {target}")
    assert not broken
