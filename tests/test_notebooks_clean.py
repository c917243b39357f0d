"""The committed notebooks are clean and use only the public interface.

Clean: valid nbformat 4 documents whose code cells carry no outputs, no execution counts and
no execution timing metadata (outputs are produced in CI by ``pytest --nbmake``, never
committed).

Public interface: the code imports nothing from ``navcore`` and from ``pipeline`` only the
names documented as public (``pipeline.read_frames``, ``pipeline.read_frame``,
``pipeline.tables.frames.iter_frames``); every ``insgps(...)`` call names a command the CLI
actually registers. The notebooks are listed in ``notebooks/README.md``.

Run as a script to strip notebooks before committing them::

    uv run python tests/test_notebooks_clean.py --strip notebooks/*.ipynb
"""

from __future__ import annotations

import ast
import json
import re
import sys
from pathlib import Path

import pytest

NOTEBOOKS_DIR = Path(__file__).resolve().parents[1] / "notebooks"
REQUIRED = (
    "01_quickstart.ipynb",
    "02_outage_analysis.ipynb",
    "03_fleet.ipynb",
    "04_noise_identification.ipynb",
)
#: pipeline names a notebook may use: module -> allowed attributes
PUBLIC = {
    "pipeline": {"read_frames", "read_frame", "tables"},
    "pipeline.tables": {"frames"},
    "pipeline.tables.frames": {"read_frames", "read_frame", "iter_frames"},
}
FORBIDDEN_TOP = {"navcore", "schemas", "tests"}


def _notebooks() -> list[Path]:
    return sorted(NOTEBOOKS_DIR.glob("*.ipynb"))


def _load(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"))


def _code(nb: dict) -> list[str]:
    return ["".join(c["source"]) if isinstance(c["source"], list) else c["source"]
            for c in nb["cells"] if c["cell_type"] == "code"]


def _python_source(cell: str) -> str:
    """Cell source with IPython magics and shell escapes (``%...``, ``!...``) blanked."""
    return "\n".join("" if line.lstrip().startswith(("%", "!")) else line for line in cell.splitlines())


def strip(path: Path) -> bool:
    """Remove outputs, execution counts and execution metadata in place; True if changed."""
    text = path.read_text(encoding="utf-8")
    nb = json.loads(text)
    for cell in nb["cells"]:
        if cell["cell_type"] == "code":
            cell["outputs"] = []
            cell["execution_count"] = None
        cell.get("metadata", {}).pop("execution", None)
    new = json.dumps(nb, indent=1, ensure_ascii=False) + "\n"
    if new != text:
        path.write_text(new, encoding="utf-8")
        return True
    return False


# --- the checks themselves, as functions so that they can be tested on bad input --------


def output_problems(nb: dict) -> list[str]:
    probs = []
    if nb.get("nbformat") != 4:
        probs.append(f"nbformat {nb.get('nbformat')!r}, expected 4")
    for i, cell in enumerate(nb.get("cells", [])):
        if cell.get("cell_type") == "code":
            if cell.get("outputs"):
                probs.append(f"cell {i}: has outputs")
            if cell.get("execution_count") is not None:
                probs.append(f"cell {i}: execution_count {cell['execution_count']}")
        if "execution" in cell.get("metadata", {}):
            probs.append(f"cell {i}: execution timing metadata")
    return probs


def api_problems(nb: dict, commands: set[str]) -> list[str]:
    probs = []
    aliases: dict[str, str] = {}  # local name -> module path it stands for
    for i, cell in enumerate(_code(nb)):
        try:
            tree = ast.parse(_python_source(cell))
        except SyntaxError as e:
            probs.append(f"cell {i}: syntax error {e}")
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    top = a.name.split(".")[0]
                    if top in FORBIDDEN_TOP:
                        probs.append(f"cell {i}: import {a.name}")
                    elif top == "pipeline":
                        if a.name not in PUBLIC:
                            probs.append(f"cell {i}: import {a.name} (not public)")
                        aliases[a.asname or top] = a.name if a.asname else "pipeline"
            elif isinstance(node, ast.ImportFrom):
                mod = node.module or ""
                top = mod.split(".")[0]
                if node.level or top in FORBIDDEN_TOP:
                    probs.append(f"cell {i}: from {'.' * node.level}{mod} import ...")
                elif top == "pipeline":
                    allowed = PUBLIC.get(mod)
                    for a in node.names:
                        if allowed is None or a.name not in allowed:
                            probs.append(f"cell {i}: from {mod} import {a.name} (not public)")
                        elif f"{mod}.{a.name}" in PUBLIC:
                            aliases[a.asname or a.name] = f"{mod}.{a.name}"
            elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
                mod = aliases.get(node.value.id)
                if mod is not None and node.attr not in PUBLIC[mod]:
                    probs.append(f"cell {i}: {node.value.id}.{node.attr} (not public)")
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "insgps":
                if not node.args or not isinstance(node.args[0], ast.Constant) or not isinstance(node.args[0].value, str):
                    probs.append(f"cell {i}: insgps(...) without a literal command name")
                elif node.args[0].value not in commands:
                    probs.append(f"cell {i}: insgps {node.args[0].value!r} is not a CLI command")
        for m in re.finditer(r"^\s*!\s*insgps\s+(\S+)", cell, flags=re.M):
            if m.group(1) not in commands:
                probs.append(f"cell {i}: !insgps {m.group(1)!r} is not a CLI command")
    return probs


@pytest.fixture(scope="module")
def cli_commands() -> set[str]:
    import typer.main

    from pipeline.cli.app import app

    return set(typer.main.get_command(app).commands)


# --- tests -------------------------------------------------------------------------------


def test_required_notebooks_exist_and_are_listed():
    names = {p.name for p in _notebooks()}
    assert set(REQUIRED) <= names
    readme = (NOTEBOOKS_DIR / "README.md").read_text(encoding="utf-8")
    for name in names:
        assert f"`{name}`" in readme, f"{name} missing from notebooks/README.md"


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.name)
def test_notebook_committed_without_outputs(path):
    nb = _load(path)
    assert output_problems(nb) == []
    assert nb["metadata"]["kernelspec"]["name"] == "python3"
    assert sum(c["cell_type"] == "code" for c in nb["cells"]) >= 5
    assert any(c["cell_type"] == "markdown" for c in nb["cells"])


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.name)
def test_notebook_uses_public_api_only(path, cli_commands):
    nb = _load(path)
    assert api_problems(nb, cli_commands) == []
    # it does drive the tool: at least one CLI command
    calls = [m for cell in _code(nb) for m in re.findall(r"\binsgps\(\s*\"(\w+)\"", cell)]
    assert calls, "no insgps command in the notebook"


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.name)
def test_notebook_is_self_contained(path):
    """Data go to a temporary directory that the notebook removes; no absolute paths into
    this machine; every cell that simulates passes a seed."""
    cells = _code(_load(path))
    src = "\n".join(cells)
    assert "tempfile.mkdtemp" in src and "shutil.rmtree(workdir)" in cells[-1]
    assert not re.search(r"[\"'](/work|/home|/tmp|[A-Za-z]:\\\\)", src)
    for cell in cells:
        if re.search(r"insgps\(\s*\"simulate\"", cell):
            assert "\"--seed\"" in cell, cell


# --- the checks catch what they should (so the tests above could fail) --------------------

_CLEAN = {"nbformat": 4, "nbformat_minor": 5, "metadata": {}, "cells": [
    {"cell_type": "code", "id": "a", "metadata": {}, "source": "import pipeline\nx = pipeline.read_frames('r.mcap')",
     "outputs": [], "execution_count": None}]}


def _with_cell(source: str, **extra) -> dict:
    cell = {"cell_type": "code", "id": "b", "metadata": {}, "source": source, "outputs": [], "execution_count": None}
    cell.update(extra)
    return {**_CLEAN, "cells": _CLEAN["cells"] + [cell]}


def test_checks_accept_a_clean_notebook():
    assert output_problems(_CLEAN) == []
    assert api_problems(_CLEAN, {"process"}) == []


@pytest.mark.parametrize("extra, expected", [
    ({"outputs": [{"output_type": "stream", "name": "stdout", "text": "x"}]}, "has outputs"),
    ({"execution_count": 3}, "execution_count 3"),
    ({"metadata": {"execution": {"iopub.execute_input": "2026-01-01"}}}, "execution timing"),
])
def test_output_check_catches(extra, expected):
    probs = output_problems(_with_cell("1", **extra))
    assert len(probs) == 1 and expected in probs[0]


@pytest.mark.parametrize("source, expected", [
    ("import navcore.sim.simulate", "import navcore.sim.simulate"),
    ("from navcore.ins.earth import meridian_radius", "from navcore.ins.earth"),
    ("from pipeline.processing.process import process_recording", "process_recording (not public)"),
    ("from pipeline.tables import frames\nimport pipeline.mcap.writer", "pipeline.mcap.writer (not public)"),
    ("pipeline.processing.process.process_recording('x')", "pipeline.processing (not public)"),
    ("from . import x", "from . import"),
    ("insgps('frobnicate', 'x')", "'frobnicate' is not a CLI command"),
    ("!insgps frobnicate x", "'frobnicate' is not a CLI command"),
    ("cmd = 'process'\ninsgps(cmd)", "without a literal command name"),
])
def test_api_check_catches(source, expected):
    probs = api_problems(_with_cell(source), {"process"})
    assert len(probs) == 1 and expected in probs[0], probs


def test_strip_removes_outputs(tmp_path):
    p = tmp_path / "n.ipynb"
    dirty = _with_cell("1", outputs=[{"output_type": "stream", "name": "stdout", "text": "x"}], execution_count=2,
                       metadata={"execution": {"shell.execute_reply": "t"}})
    p.write_text(json.dumps(dirty), encoding="utf-8")
    assert output_problems(_load(p)) != []
    assert strip(p) is True
    assert output_problems(_load(p)) == []
    assert strip(p) is False  # idempotent
    assert _code(_load(p)) == _code(dirty)


if __name__ == "__main__":
    if len(sys.argv) < 3 or sys.argv[1] != "--strip":
        sys.exit("usage: python tests/test_notebooks_clean.py --strip NOTEBOOK.ipynb ...")
    for arg in sys.argv[2:]:
        print(("stripped " if strip(Path(arg)) else "clean    ") + arg)
