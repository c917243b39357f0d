"""numba's import without three modules it imports for nothing in this project's processes.

numba's start-up imports, before anything is compiled or loaded:

- ``scipy`` (``numba/__init__.py``, ``_ensure_critical_deps``), only to refuse a SciPy older
  than 1.0;
- ``yaml`` (``numba.core.config``), to read a ``.numba_config.yaml`` in the current
  directory when there is one;
- ``importlib.metadata`` (``numba.core.entrypoints``), to run the ``init`` entry points of
  the ``numba_extensions`` group (numba's documented extension mechanism) before the first
  compilation or cache load; the scan of every installed distribution's metadata
  (``entry_points()``) follows at the first call of any kernel.

On this project's machines these took 0.04-0.05 s of every process that loads a kernel (the
fork server of ``insgps batch`` among them): ``importlib.metadata`` brings in ``email``,
``zipfile``, ``csv`` and the rest. :func:`install` adds import hooks
(:mod:`pipeline.runtime.import_hooks`) that keep numba's behaviour and skip the cost:

- while ``numba/__init__.py`` runs, ``scipy`` cannot be imported (a ``None`` entry in
  ``sys.modules``, removed afterwards): the version check finds no SciPy and passes. The
  project's lock file holds a SciPy >= 1.0 where one is installed at all, and any later
  ``import scipy`` works as usual;
- while ``numba.core.config`` and ``numba.core.entrypoints`` run, ``yaml`` and
  ``importlib.metadata`` are stand-ins (:class:`Deferred`) that import the real module at
  their first attribute access (reading a config file, scanning entry points); the stand-ins
  leave ``sys.modules`` afterwards, so everyone else imports the real modules. ``yaml`` is
  only deferred when it is installed (numba's ``_HAVE_YAML`` stays what it would be) and no
  ``.numba_config.yaml`` is in the current directory;
- ``init_all`` first looks for the word ``numba_extensions`` in the ``entry_points.txt`` of
  every distribution directory on ``sys.path`` (:func:`may_have_numba_extensions`, a few
  milliseconds); only when one has it, or when something on ``sys.path`` cannot be read this
  way (a zip file or an egg, or a meta path finder that finds distributions besides
  ``importlib``'s own), does numba's own ``init_all`` run and scan all the metadata. An
  extension installed in the environment is therefore initialized as numba would.

``INSGPS_NUMBA_FULL_SETUP=1`` keeps numba's own behaviour, as for
:mod:`pipeline.runtime.numba_fast_load`. Nothing is done when numba is already imported, or
when the installed numba is not the version this was tested on
(:mod:`pipeline.runtime.numba_versions`).
"""

from __future__ import annotations

import os
import sys
import types

from pipeline.runtime.import_hooks import install as _install_hook
from pipeline.runtime.numba_versions import tested as _tested

_CONFIG_FILE = ".numba_config.yaml"  # numba.core.config._config_fname


class Deferred(types.ModuleType):
    """Stands for module ``name`` and imports it at the first attribute access (the real
    module's attribute is then returned; :func:`object.__getattribute__` attributes of a
    module object, ``__name__``, ``__spec__``, ..., stay the stand-in's)."""

    def __getattr__(self, attr):
        import importlib

        if sys.modules.get(self.__name__) is self:
            del sys.modules[self.__name__]
        return getattr(importlib.import_module(self.__name__), attr)


def _with_stand_ins(names, exec_module, module) -> None:
    """Run ``exec_module(module)`` with :class:`Deferred` stand-ins in ``sys.modules`` for
    those of ``names`` not imported yet; the stand-ins leave ``sys.modules`` afterwards."""
    placed = []
    for n in names:
        if n not in sys.modules:
            sys.modules[n] = stand_in = Deferred(n)
            placed.append((n, stand_in))
    try:
        exec_module(module)
    finally:
        for n, stand_in in placed:
            if sys.modules.get(n) is stand_in:
                del sys.modules[n]


def _numba_without_scipy(exec_module, module) -> None:
    if "scipy" in sys.modules:  # imported already: nothing to save
        return exec_module(module)
    sys.modules["scipy"] = None
    try:
        return exec_module(module)
    finally:
        if "scipy" in sys.modules and sys.modules["scipy"] is None:
            del sys.modules["scipy"]


def _config_with_deferred_yaml(exec_module, module) -> None:
    import importlib.util

    if "yaml" in sys.modules or os.path.exists(_CONFIG_FILE) or importlib.util.find_spec("yaml") is None:
        return exec_module(module)
    return _with_stand_ins(("yaml",), exec_module, module)


def may_have_numba_extensions() -> bool:
    """False only when no distribution on ``sys.path`` declares an entry point of the
    ``numba_extensions`` group: no ``*.dist-info`` / ``*.egg-info`` directory there has
    ``numba_extensions`` in its ``entry_points.txt`` (the file that holds a distribution's
    entry points, Python packaging specifications, "Entry points specification"), nothing
    on ``sys.path`` is a zip file or an egg, and no meta path finder but ``importlib``'s
    ``PathFinder`` finds distributions. True otherwise (numba's own scan decides)."""
    import importlib.machinery

    for finder in sys.meta_path:
        if hasattr(finder, "find_distributions") and finder is not importlib.machinery.PathFinder:
            return True
    for entry in sys.path:
        base = entry or os.getcwd()
        if not isinstance(base, str):
            return True
        if not os.path.isdir(base):
            if os.path.exists(base):
                return True  # a zip file (zipimport)
            continue
        try:
            names = os.listdir(base)
        except OSError:
            return True
        for name in names:
            if name.endswith(".egg"):
                return True
            if name.endswith((".dist-info", ".egg-info")):
                path = os.path.join(base, name, "entry_points.txt")
                try:
                    with open(path, "rb") as f:
                        if b"numba_extensions" in f.read():
                            return True
                except FileNotFoundError:
                    continue
                except OSError:
                    if os.path.isdir(os.path.join(base, name)):
                        return True
    return False


def _entrypoints_deferred(exec_module, module) -> None:
    _with_stand_ins(("importlib.metadata",), exec_module, module)
    numba_init_all = module.init_all

    def init_all() -> None:
        if module._already_initialized:
            return
        if not may_have_numba_extensions():
            module._already_initialized = True  # what numba's init_all sets, having found none
            return
        numba_init_all()

    init_all.__doc__ = numba_init_all.__doc__
    module.init_all = init_all


#: the distributions whose tested versions this patch needs (pipeline.runtime.numba_versions)
REQUIRES = ("numba",)


def install() -> bool:
    """Add the hooks (once; nothing when numba is imported, ``INSGPS_NUMBA_FULL_SETUP`` is set
    or numba is not the version tested); True if they are in place."""
    if os.environ.get("INSGPS_NUMBA_FULL_SETUP", "") not in ("", "0") or "numba" in sys.modules:
        return False
    if not _tested(REQUIRES):
        return False
    _install_hook("numba", _numba_without_scipy)
    _install_hook("numba.core.config", _config_with_deferred_yaml)
    _install_hook("numba.core.entrypoints", _entrypoints_deferred)
    return True
