"""The README and ``docs/`` kept true to the repository (read as text; nothing is run):

* CI (``.ci/run``) runs the README's test command verbatim, and the README still shows both quick-start commands;
* every relative link in README.md and docs/*.md points to a file that exists, and every ``#anchor`` to a heading
  of that file (GitHub's heading slugs);
* the module map in ``docs/layout.md`` names exactly the modules under ``src/formation4d/``;
* every ``formation4d`` command is in the README's command table.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import formation4d.cli

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"
DOCS = REPO / "docs"
SRC = REPO / "src" / "formation4d"

TEST_COMMAND = 'pip install -e ".[test]" && python -m pytest'
DEMO_COMMAND = 'pip install ".[all]" && formation4d demo'

PENDING: set = set()
"""Pages linked from the index that another branch is writing (remove a name once its page has landed)."""


def _pages():
    return [README] + sorted(DOCS.glob("*.md"))


def _slug(heading: str) -> str:
    """GitHub's anchor for a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(path: Path) -> set:
    text = re.sub(r"^```.*?^```", "", path.read_text(), flags=re.M | re.S)
    return {_slug(m.group(1)) for m in re.finditer(r"^#+ (.*)$", text, re.M)}


def test_ci_runs_the_readme_test_command_verbatim():
    ci = (REPO / ".ci" / "run").read_text().splitlines()
    assert ci[-1] == TEST_COMMAND
    readme = README.read_text().splitlines()
    assert TEST_COMMAND in readme
    assert DEMO_COMMAND in readme


def test_readme_is_a_front_door():
    assert len(README.read_text().splitlines()) < 250


def test_every_relative_link_resolves():
    bad = []
    for page in _pages():
        for m in re.finditer(r"\]\(([^)\s]+)\)", page.read_text()):
            target = m.group(1)
            if re.match(r"[a-z]+:", target):
                continue
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            rel = dest.relative_to(REPO).as_posix() if dest.is_relative_to(REPO) else str(dest)
            if rel in PENDING:
                continue
            if not dest.exists():
                bad.append(f"{page.name}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                bad.append(f"{page.name}: {target} (no such heading)")
    assert bad == []


def _mapped_modules(text: str) -> set:
    """Module paths named in the layout page's tree (``formation4d/`` block): ``pkg/mod.py`` and ``mod.py``."""
    block = text.split("```\nformation4d/\n", 1)[1].split("```", 1)[0]
    out, package = set(), ""
    for line in block.splitlines():
        indent = len(line) - len(line.lstrip())
        names = re.split(r"\S\s{2,}", line.strip() + "  ", maxsplit=1)[0]
        if indent <= 2:
            package = ""
        tokens = re.findall(r"[\w]+(?:\.py|/)", line.strip()[: len(names) + 1])
        for tok in tokens:
            if tok.endswith("/"):
                package = tok
            else:
                out.add(package + tok if indent > 2 else tok)
    return out


def test_layout_page_names_every_module():
    source = set()
    for path in SRC.rglob("*.py"):
        rel = path.relative_to(SRC).as_posix()
        if path.name == "__main__.py" or (path.name == "__init__.py" and rel != "__init__.py"):
            continue
        source.add(rel)
    mapped = _mapped_modules((DOCS / "layout.md").read_text())
    assert sorted(source - mapped) == [], "modules missing from docs/layout.md"
    assert sorted(mapped - source) == [], "docs/layout.md names modules that do not exist"


def _commands() -> list:
    parser = formation4d.cli.build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return list(sub.choices)


def test_readme_lists_every_command():
    readme = README.read_text()
    commands = _commands()
    assert len(commands) == len(formation4d.cli.COMMANDS)
    missing = [c for c in commands if f"| `formation4d {c}" not in readme]
    assert missing == []
