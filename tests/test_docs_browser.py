"""The docs site as a reader sees it: `mkdocs build` into a temporary folder, every page opened in a real headless
Chromium (Debian's chromium + chromium-driver). No page may show an element Markdown does not make (help text such
as `<video>` read as a tag), a list rendered as one paragraph of literal "- " lines, a table rendered as text, or
an empty table cell; and every cell of the CLI reference reads exactly as the typer app's help says. Keeps
screenshots at `runs/test-artifacts/docs-cli-reference.png` and `docs-guide.png`."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import typer
from helpers import NEEDS_BROWSER, NEEDS_MKDOCS

from handover_cli.dev.reference import aliases, default_text, help_text, panels, root_command, walk

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "runs" / "test-artifacts"

pytestmark = [*NEEDS_BROWSER, NEEDS_MKDOCS]

# What Python-Markdown, its extensions and Material's scripts put in a page's article; anything else there came
# from text read as HTML.
ELEMENTS = (
    "a abbr article blockquote br button code dd del details div dl dt em h1 h2 h3 h4 h5 h6 hr img kbd li mark nav "
    "ol p path pre span strong sub summary sup svg table tbody td th thead tr ul"
).split()

# One problem per line: the page's defects in the rendered DOM (after Material's scripts ran).
DEFECTS = """
const article = document.querySelector('article');
if (!article) return ['no <article> element'];
const allowed = new Set(arguments[0]);
const where = el => (el.closest('tr, p, li, h1, h2, h3, h4, pre') || el).textContent
  .replace(/\\s+/g, ' ').trim().slice(0, 100);
const problems = [];
for (const el of article.querySelectorAll('*')) {
  const tag = el.tagName.toLowerCase();
  if (!allowed.has(tag) || el instanceof HTMLUnknownElement) problems.push(`element <${tag}> in: ${where(el)}`);
}
for (const p of article.querySelectorAll('p')) {
  for (const line of p.textContent.split('\\n')) {
    if (/^\\s*([-*+]|\\d+\\.)\\s/.test(line)) problems.push(`list item as paragraph text: ${line.trim()}`);
    if (/^\\s*\\|.*\\|\\s*$/.test(line)) problems.push(`table row as paragraph text: ${line.trim()}`);
  }
}
for (const cell of article.querySelectorAll('td, th')) {
  if (!cell.textContent.trim()) problems.push(`empty table cell in row: ${where(cell)}`);
}
return problems;
"""

# Each h2/h3 of the page: its text (permalink sign dropped), the links of the paragraphs under it, and its tables as
# [title, rows]: the first header cell, the body rows as cell texts, whitespace collapsed.
SECTIONS = """
const text = el => el.textContent.replace(/\\s+/g, ' ').trim();
const sections = [];
for (const heading of document.querySelectorAll('article h2, article h3')) {
  const section = {title: text(heading).replace(/¶$/, '').trim(), id: heading.id, links: [], tables: []};
  for (let el = heading.nextElementSibling; el && !/^H[23]$/.test(el.tagName); el = el.nextElementSibling) {
    if (el.tagName === 'P') for (const a of el.querySelectorAll('a')) section.links.push(a.getAttribute('href'));
    const table = el.tagName === 'TABLE' ? el : el.querySelector('table');  // Material wraps tables in divs
    if (table) {
      const rows = [...table.querySelectorAll('tbody tr')].map(tr => [...tr.children].map(text));
      section.tables.push([text(table.querySelector('thead th')), rows]);
    }
  }
  sections.push(section);
}
return sections;
"""


def open_page(browser, page: Path) -> None:
    """`page`, once its article is there: on a loaded 2-core machine Chromium may run the check before the
    document is parsed (CI saw "no <article> element" once on a page that has one)."""
    browser.get(page.as_uri())
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not browser.execute_script("return document.querySelector('article')"):
        time.sleep(0.1)


def screenshot(browser, name: str, element_id: str | None = None) -> None:
    """The viewport, scrolled to `element_id` (just below Material's 64 px header) when given, as
    runs/test-artifacts/NAME."""
    if element_id:
        browser.execute_script(
            "document.getElementById(arguments[0]).scrollIntoView(); window.scrollBy(0, -64)", element_id
        )
        time.sleep(0.5)  # Material's header swaps its title with a short animation after a scroll
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    browser.save_screenshot(str(ARTIFACTS / name))


def test_no_page_shows_stray_elements_paragraph_lists_or_empty_cells(browser, docs_site):
    pages = sorted(docs_site.rglob("*.html"))
    expected = {"index.html", "perception.html", "reference/cli.html"}
    assert expected <= {p.relative_to(docs_site).as_posix() for p in pages}
    found = []
    for page in pages:
        open_page(browser, page)
        found += [f"{page.relative_to(docs_site)}: {problem}" for problem in browser.execute_script(DEFECTS, ELEMENTS)]
    open_page(browser, docs_site / "perception.html")
    screenshot(browser, "docs-guide.png", "handover-extract-frames-to-the-feature-store")
    assert not found, "\n".join(found)


def _expected_tables(command, title: str) -> list[list]:
    """The CLI reference's tables of `command` as a reader should read them, one per help panel under its title:
    an argument's metavar (`...` when it takes several), an option as `--help` names it, the help text and the
    default, code spans shown without their backticks."""
    context = typer.Context(command, info_name=title)
    return [
        [
            panel,
            [
                [
                    param.get_help_record(context)[0]
                    if param.param_type_name == "option"
                    else f"{param.metavar}{'...' if param.nargs != 1 else ''}",
                    help_text(param).replace("`", ""),
                    default_text(param).replace("`", ""),
                ]
                for param in params
            ],
        ]
        for panel, params in panels(command)
    ]


def test_the_cli_reference_reads_as_the_apps_help(browser, docs_site):
    open_page(browser, docs_site / "reference" / "cli.html")
    sections = {section["title"]: section for section in browser.execute_script(SECTIONS)}
    commands = dict(walk(root_command()))
    alias_of = aliases(commands)
    assert len(alias_of) >= 2
    assert set(sections) == {" ".join(["handover", *path]) for path in commands if path not in alias_of}
    for path, section in sections.items():
        command = commands[tuple(path.split()[1:])]
        assert section["tables"] == _expected_tables(command, path), path
    screenshot(browser, "docs-cli-reference.png", "handover-slice")


# The `code` elements of the article's tables' first column that a line break splits (a flag broken at its hyphen,
# a file name mid-word), and its code blocks wider than the text column they are shown in.
BROKEN = """
const article = document.querySelector('article');
const split = [...article.querySelectorAll('td:first-child code')]
  .filter(code => code.getClientRects().length > 1).map(code => code.textContent);
const wide = [...article.querySelectorAll('pre > code')]
  .filter(code => code.scrollWidth > code.clientWidth).map(code => code.textContent.split('\\n')[0]);
return [split, wide];
"""


@pytest.mark.parametrize("page", ["architecture.html", "reference/cli.html"])
def test_no_flag_or_file_name_is_broken_and_every_diagram_fits_its_column(browser, docs_site, page):
    open_page(browser, docs_site / page)
    assert browser.execute_script("return document.querySelectorAll('article td:first-child code').length") > 20
    assert browser.execute_script(BROKEN) == [[], []]
    if page == "architecture.html":
        assert browser.execute_script("return document.querySelector('article h1').firstChild.textContent") == (
            "Architecture"
        )
        assert "Architecture" in browser.execute_script(
            "return document.querySelector('.md-nav__link--active').textContent"
        )
        screenshot(browser, "docs-architecture.png", "data-flow")
