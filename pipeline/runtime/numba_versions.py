"""The numba and llvmlite versions the patches of :mod:`pipeline.runtime` were tested on.

Each patch replaces or wraps private functions of numba (and calls llvmlite's C functions
directly): it is only right for the code it was written against. :func:`tested` says whether
the numba and llvmlite installed are exactly the versions of :data:`TESTED` (those of the
project's lock file, ``uv.lock``; ``tests/test_runtime_gate.py`` checks that they agree).
With any other version each patch's ``install`` does nothing and the process runs plain
numba: slower to start, never wrong.

The versions are read without importing numba or llvmlite (the import hooks must be in place
before numba's first import): from the module's ``__version__`` when it is imported already,
else from the name of the distribution's ``<name>-<version>.dist-info`` directory beside the
package (the wheel format's layout, which pip and uv install). When that cannot be told (no
such directory, or more than one), the version is unknown and nothing is patched.
"""

from __future__ import annotations

import os
import sys

#: distribution -> the version the patches were tested on (uv.lock)
TESTED = {"numba": "0.68.1", "llvmlite": "0.50.0"}


def installed_version(name: str) -> str | None:
    """The version of distribution ``name`` (a top-level package of the same name) as
    installed, or None when it is not installed or cannot be told (module doc)."""
    mod = sys.modules.get(name)
    if mod is not None:
        v = getattr(mod, "__version__", None)
        return v if isinstance(v, str) else None
    import importlib.machinery

    spec = importlib.machinery.PathFinder.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        return None
    parent = os.path.dirname(os.path.abspath(list(spec.submodule_search_locations)[0]))
    try:
        names = os.listdir(parent)
    except OSError:
        return None
    prefix = f"{name}-"
    found = [n[len(prefix):-len(".dist-info")] for n in names
             if n.startswith(prefix) and n.endswith(".dist-info")]
    return found[0] if len(found) == 1 else None


def tested(names: tuple[str, ...] = ("numba", "llvmlite")) -> bool:
    """True when every distribution of ``names`` is installed at its :data:`TESTED` version."""
    return all(installed_version(n) == TESTED[n] for n in names)
