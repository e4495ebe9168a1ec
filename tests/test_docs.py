# The README as a front page and the docs behind it: its length, its short results table, and every relative link.
import json
import re
import unicodedata

from controller.results.summary import render, short_table
from tests.conftest import REPOSITORY
from tests.controller.test_report import CLOSE, MARKED, NUMBER, OPEN, _traced

README = REPOSITORY / "README.md"
PAGES = [README, *sorted((REPOSITORY / "docs").rglob("*.md"))]
SUMMARY_JSON = REPOSITORY / "docs" / "results" / "summary.json"
FENCED = re.compile(r"^```.*?^```", flags=re.S | re.M)
INLINE_CODE = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _results():
    return json.loads(SUMMARY_JSON.read_text())


def test_the_readme_is_a_front_page_of_at_most_200_lines():
    assert len(README.read_text().splitlines()) <= 200


def test_the_readme_table_is_the_short_table_of_summary_json():
    expected = short_table(_results())
    assert 3 <= len(expected.splitlines()) - 2 <= 10, expected
    assert expected in README.read_text(), f"README's results table is stale; summary.json gives:\n{expected}"


def test_every_number_in_the_readme_table_comes_from_the_run():
    """Rendered from summary.json with every number traced: each number in the
    "this machine" column is printed from a run value, none written into the code."""
    results = _results()
    traced = short_table(_traced(results))
    assert traced.replace(OPEN, "").replace(CLOSE, "") == short_table(results), "tracing changed the table"
    for row in traced.splitlines()[2:]:
        measured = row.strip("|").split("|")[1]
        assert not NUMBER.findall(MARKED.sub(" ", measured)), f"{measured!r}: a number that did not come from the run"
        assert MARKED.search(measured), f"{measured!r}: no measured number"


def test_summary_md_is_rendered_from_summary_json():
    results = _results()
    assert (REPOSITORY / "docs" / "results" / "summary.md").read_text() == render(results, results["command"],
                                                                                  results["plots"])


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens."""
    text = unicodedata.normalize("NFC", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(page) -> set[str]:
    anchors, seen = set(), {}
    for heading in re.findall(r"^#{1,6} (.+)$", FENCED.sub("", page.read_text()), flags=re.M):
        slug = _slug(heading)
        anchors.add(slug if slug not in seen else f"{slug}-{seen[slug]}")
        seen[slug] = seen.get(slug, 0) + 1
    return anchors


def _relative_links(page):
    text = INLINE_CODE.sub("", FENCED.sub("", page.read_text()))
    return [target for target in LINK.findall(text) if not re.match(r"[a-z]+:", target)]


def test_every_relative_link_points_to_an_existing_file_and_heading():
    checked = 0
    for page in PAGES:
        for target in _relative_links(page):
            path, _, anchor = target.partition("#")
            linked = (page.parent / path).resolve() if path else page
            where = f"{page.relative_to(REPOSITORY)}: {target}"
            assert linked.is_file(), f"{where}: no such file"
            if anchor:
                assert anchor in _anchors(linked), f"{where}: no such heading"
            if linked.suffix == ".png":
                assert linked.read_bytes()[:8] == PNG_SIGNATURE, f"{where}: not a PNG"
            checked += 1
    assert checked >= 40


def test_every_page_starts_with_a_title():
    for page in PAGES:
        assert page.read_text().startswith("# "), page.relative_to(REPOSITORY)
