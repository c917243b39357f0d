"""numba's import without scipy, yaml and importlib.metadata (:mod:`pipeline.runtime.numba_lean_start`),
and numba's behaviour kept: the SciPy check, a ``.numba_config.yaml``, and the ``init``
entry points of installed numba extensions."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

from pipeline.runtime import numba_lean_start as lean

ROOT = Path(__file__).resolve().parents[1]

_CHILD = textwrap.dedent(
    """
    import json, os, sys
    from pipeline import runtime
    runtime.patch_numba()  # the hooks, as an insgps process installs them
    import numpy as np
    import numba
    from navcore.ins.rotations import quat_mult   # a cached kernel: loads through numba's start-up
    q = quat_mult(np.array([1.0, 0, 0, 0]), np.array([0.0, 1, 0, 0]))
    import numba.core.config as cfg
    print(json.dumps({
        "loaded": [n for n in ("scipy", "yaml", "importlib.metadata", "email") if n in sys.modules],
        "quat": q.tolist(),
        "have_yaml": cfg._HAVE_YAML,
        "color_scheme": cfg.COLOR_SCHEME,
        "ext_init": os.environ.get("FAKE_NUMBA_EXT_INIT", ""),
    }))
    """
)


def _run(cwd: Path = ROOT, extra_path: Path | None = None, full_setup: bool = False) -> dict:
    env = dict(os.environ)
    env.pop("INSGPS_NUMBA_FULL_SETUP", None)
    env.pop("NUMBA_COLOR_SCHEME", None)
    if full_setup:
        env["INSGPS_NUMBA_FULL_SETUP"] = "1"
    paths = [str(ROOT)] + ([str(extra_path)] if extra_path else [])
    env["PYTHONPATH"] = os.pathsep.join(paths + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    out = subprocess.run([sys.executable, "-c", _CHILD], cwd=cwd, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _yaml_installed() -> bool:
    import importlib.util

    return importlib.util.find_spec("yaml") is not None


def test_kernel_runs_without_the_three_imports():
    r = _run()
    assert r["quat"] == [0.0, 1.0, 0.0, 0.0]
    assert r["loaded"] == []
    assert r["have_yaml"] is _yaml_installed()  # numba's own answer to "is YAML there?"


def test_full_setup_switch_keeps_numbas_imports():
    r = _run(full_setup=True)
    assert "importlib.metadata" in r["loaded"]
    if _yaml_installed():
        assert "yaml" in r["loaded"]


def test_numba_config_file_is_still_read(tmp_path):
    assert _yaml_installed()  # (pyyaml is in this project's environment)
    (tmp_path / ".numba_config.yaml").write_text("color_scheme: light_bg\n")
    assert _run(cwd=tmp_path)["color_scheme"] == "light_bg"
    assert _run(cwd=ROOT)["color_scheme"] != "light_bg"


def _fake_extension(root: Path, group: str = "numba_extensions") -> Path:
    """A distribution ``fakeext`` whose ``init`` entry point marks the environment."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "fakeext.py").write_text("import os\n\ndef init():\n    os.environ['FAKE_NUMBA_EXT_INIT'] = 'called'\n")
    dist = root / "fakeext-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: fakeext\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[{group}]\ninit = fakeext:init\n")
    return root


def test_installed_numba_extension_is_initialized(tmp_path):
    r = _run(extra_path=_fake_extension(tmp_path / "site"))
    assert r["ext_init"] == "called"
    assert r["quat"] == [0.0, 1.0, 0.0, 0.0]


def test_entry_points_of_another_group_are_not_an_extension(tmp_path):
    r = _run(extra_path=_fake_extension(tmp_path / "site", group="console_scripts"))
    assert r["ext_init"] == ""
    assert "importlib.metadata" not in r["loaded"]


def test_may_have_numba_extensions(tmp_path, monkeypatch):
    plain = tmp_path / "plain"
    _fake_extension(plain, group="console_scripts")
    (plain / "old.egg-info").write_text("Metadata-Version: 1.0\n")  # a file, not a directory
    import importlib.machinery

    # the interpreter's own finders only (what other packages add to sys.meta_path is not
    # this test's subject: a finder of distributions makes the answer True, checked below)
    standard = [f for f in sys.meta_path if not hasattr(f, "find_distributions")] + [importlib.machinery.PathFinder]
    monkeypatch.setattr(sys, "meta_path", standard)
    monkeypatch.setattr(sys, "path", [str(plain), str(tmp_path / "missing")])
    assert lean.may_have_numba_extensions() is False
    ext = _fake_extension(tmp_path / "ext")
    monkeypatch.setattr(sys, "path", [str(plain), str(ext)])
    assert lean.may_have_numba_extensions() is True
    z = tmp_path / "lib.zip"
    with zipfile.ZipFile(z, "w") as f:
        f.writestr("m.py", "")
    monkeypatch.setattr(sys, "path", [str(plain), str(z)])
    assert lean.may_have_numba_extensions() is True  # a zip on the path: numba's scan decides

    class Finder:
        def find_spec(self, *a):
            return None

        def find_distributions(self, *a):
            return []

    monkeypatch.setattr(sys, "path", [str(plain)])
    monkeypatch.setattr(sys, "meta_path", [Finder(), *standard])
    assert lean.may_have_numba_extensions() is True


def test_deferred_module_imports_on_first_attribute(monkeypatch):
    monkeypatch.delitem(sys.modules, "colorsys", raising=False)
    stand_in = lean.Deferred("colorsys")
    monkeypatch.setitem(sys.modules, "colorsys", stand_in)
    assert stand_in.rgb_to_hsv(1.0, 0.0, 0.0) == (0.0, 1.0, 1.0)
    assert sys.modules["colorsys"] is not stand_in  # the real module took its place
