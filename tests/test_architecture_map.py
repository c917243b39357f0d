"""docs/architecture.md is the map of the code: its room map and module tables name every
subpackage and module of ``navcore`` and ``pipeline``, and nothing that is not there."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")


def _section(title: str) -> str:
    start = DOC.index(title)
    nxt = DOC.find("\n## ", start + len(title))
    return DOC[start:] if nxt < 0 else DOC[start:nxt]


def _rooms_on_disk(pkg: str) -> set[str]:
    return {p.parent.name for p in (ROOT / pkg).glob("*/__init__.py")}


def _modules_on_disk(pkg: str) -> set[str]:
    """Dotted names relative to ``pkg`` of every module but the ``__init__`` files."""
    out = set()
    for p in (ROOT / pkg).rglob("*.py"):
        if p.name == "__init__.py" or "__pycache__" in p.parts:
            continue
        out.add(".".join(p.relative_to(ROOT / pkg).with_suffix("").parts))
    return out


def _map_block() -> list[str]:
    block = _section("## The map")
    m = re.search(r"```text\n(.*?)```", block, re.S)
    assert m, "docs/architecture.md: the map has no text block"
    return m.group(1).splitlines()


def _map_entries(pkg: str) -> tuple[set[str], set[str]]:
    """(rooms, top-level modules) the map lists under ``pkg/``."""
    lines = _map_block()
    i = next(k for k, ln in enumerate(lines) if ln.startswith(pkg + "/"))
    rooms, tops = set(), set()
    for ln in lines[i + 1:]:
        if not ln.startswith("  "):
            break
        head = re.split(r"\s{2,}", ln.strip())[0]
        if head.endswith("/"):
            rooms.add(head[:-1])
        else:
            tops.update(x.strip() for x in head.split(","))
    return rooms, tops


def _table_modules(section: str) -> set[str]:
    """Module names of the first column of every table in ``section`` (``a``, ``a.b``, ``a + b``,
    ``cli.cmd_<name>`` expanded against the tree later)."""
    out = set()
    for ln in section.splitlines():
        if not ln.startswith("| `"):
            continue
        first = ln.split("|")[1]
        out.update(re.findall(r"`([A-Za-z0-9_.<>]+)`", first))
    return out


def _expand(names: set[str], on_disk: set[str]) -> set[str]:
    out = set()
    for n in names:
        if "<" in n:
            pat = re.compile("^" + re.escape(n.split("<")[0]) + r"\w+$")
            hits = {m for m in on_disk if pat.match(m)}
            assert hits, f"docs/architecture.md: {n} matches no module"
            out |= hits
        else:
            out.add(n)
    return out


def test_the_map_names_every_room_and_top_module():
    for pkg in ("navcore", "pipeline"):
        rooms, tops = _map_entries(pkg)
        assert rooms == _rooms_on_disk(pkg), pkg
        top_on_disk = {p.stem for p in (ROOT / pkg).glob("*.py") if p.name != "__init__.py"}
        assert tops == top_on_disk, pkg
    assert any(ln.startswith("schemas/") for ln in _map_block())


def test_the_module_tables_match_the_tree():
    nav_disk = _modules_on_disk("navcore")
    nav = _expand(_table_modules(_section("## navcore")), nav_disk)
    assert nav == nav_disk, (sorted(nav - nav_disk), sorted(nav_disk - nav))

    pipe_disk = _modules_on_disk("pipeline")
    section = _section("## pipeline\n")
    runtime_at = section.index("### pipeline.runtime")
    pipe = _expand(_table_modules(section[:runtime_at]), pipe_disk)
    pipe |= {"runtime." + n for n in _table_modules(section[runtime_at:])}
    assert pipe == pipe_disk, (sorted(pipe - pipe_disk), sorted(pipe_disk - pipe))


def test_every_room_says_what_it_holds():
    """Each subpackage's docstring is its one-line entry of the map's reading."""
    for pkg in ("navcore", "pipeline"):
        for room in _rooms_on_disk(pkg):
            text = (ROOT / pkg / room / "__init__.py").read_text(encoding="utf-8")
            assert text.lstrip().startswith('"""'), f"{pkg}/{room}/__init__.py has no docstring"


def _resolves(dotted: str) -> bool:
    import importlib

    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for attr in parts[k:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def test_the_docs_name_modules_that_exist():
    """Every ``navcore.…`` / ``pipeline.…`` the README and the docs name in backticks is a
    module, or a name in one, of the tree."""
    missing = []
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for n, line in enumerate(doc.read_text(encoding="utf-8").splitlines(), 1):
            for ref in re.findall(r"`((?:navcore|pipeline)(?:\.[A-Za-z_][A-Za-z0-9_]*)+)", line):
                if not _resolves(ref):
                    missing.append(f"{doc.name}:{n}: {ref}")
    assert not missing, missing
