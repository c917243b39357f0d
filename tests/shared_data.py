"""Where ``../shared/data`` is: beside this checkout, or, in a git worktree placed elsewhere,
beside the main checkout the worktree belongs to (its ``.git`` file names it)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def shared_data() -> Path:
    """The shared data folder (the first candidate that exists, else the usual place)."""
    usual = ROOT.parent / "shared" / "data"
    if usual.is_dir():
        return usual
    git = ROOT / ".git"
    if git.is_file():  # a worktree: "gitdir: <main>/.git/worktrees/<name>"
        text = git.read_text(encoding="utf-8", errors="replace").strip()
        if text.startswith("gitdir:"):
            main = Path(text.split(":", 1)[1].strip()).resolve().parents[2]
            cand = main.parent / "shared" / "data"
            if cand.is_dir():
                return cand
    return usual
