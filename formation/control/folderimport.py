"""The modules beside a user's controller file, imported for that file's folder alone.

A lab's controller in several files imports its own modules by name (``import helpers``,
``from lab.filters import Kalman``), as a script does. Python keeps one module per name in a
process, so two controller folders of one scenario (or of one sweep worker's runs), each with
its own ``helpers.py``, used to share whichever was imported first, silently, and the second
folder's log named neither file.

Here each folder's modules are imported under names of their own
(``formation_user_modules_<folder digest>_helpers``): the controller file, and every module
imported through it, runs with an ``__import__`` that maps a top-level name found beside the
controller to that folder's module, at any time (an import inside ``step`` too, and a
package's relative imports). A name the process already has (the standard library's
``json``, a package installed in the environment) is Python's, whatever file of that name is
beside the controller, as :func:`formation.provenance.controller_modules` assumes when it
lists the files a log carries.
"""

from __future__ import annotations

import builtins
import contextlib
import hashlib
import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType
from typing import Any, Iterator

PREFIX = "formation_user_modules_"


def folder_builtins(folder: Path) -> dict[str, Any]:
    """The builtins a module of ``folder`` (the controller file or a module beside it) runs
    with: Python's, with an ``__import__`` that resolves the folder's own modules."""
    _install_finder()
    return dict(builtins.__dict__, __import__=_FolderImport(folder))


def locate(directory: Path, name: str) -> tuple[Path | None, Path | None] | None:
    """Where the module ``name`` (one part of a dotted name) is in ``directory``, in Python's
    precedence for a folder on the import path: a package ``name/__init__.py`` is
    (its ``__init__.py``, its folder), else a module ``name.py`` is (the file, None), else a
    namespace package, a folder ``name/`` without ``__init__.py``, is (None, the folder);
    None if none is there. The folder's import and the log's list of the files it ran
    (:func:`module_files`) both resolve a name here, so they cannot disagree on which file a
    name is."""
    package = directory / name
    if (package / "__init__.py").is_file():
        return package / "__init__.py", package
    if (directory / f"{name}.py").is_file():
        return directory / f"{name}.py", None
    if package.is_dir():
        return None, package
    return None


def module_files(folder: Path, dotted_name: str) -> list[Path]:
    """The files in ``folder`` that importing ``dotted_name`` from it runs: each package's
    ``__init__.py`` on the way and the module itself (:func:`locate`), as far as the name
    is there."""
    files: list[Path] = []
    here: Path | None = folder
    for part in dotted_name.split("."):
        found = locate(here, part) if here is not None else None
        if found is None:
            break
        file, here = found
        if file is not None:
            files.append(file)
    return files


def module_prefix(folder: Path) -> str:
    """The start of the names ``folder``'s modules are imported under (``helpers`` is
    ``module_prefix(folder) + "helpers"`` in ``sys.modules``)."""
    real = os.path.realpath(folder)
    return f"{PREFIX}{hashlib.sha256(os.fsencode(real)).hexdigest()[:16]}_"


class _FolderImport:
    """``__import__`` for the code of one controller folder."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.prefix = module_prefix(folder)
        self._beside_cache: dict[str, bool] = {}  # an import inside step runs every tick

    def __call__(self, name: str, globals: Any = None, locals: Any = None,
                 fromlist: Any = (), level: int = 0) -> ModuleType:
        if level == 0 and name:
            top = name.partition(".")[0]
            if self.owns(top):
                return self._import(name, top, fromlist)
        return builtins.__import__(name, globals, locals, fromlist, level)

    def owns(self, top: str) -> bool:
        """Whether the top-level name ``top`` is this folder's module."""
        # once the folder's module is imported it stays the folder's, whatever the process
        # imports later under the plain name
        return self.prefix + top in sys.modules or (top not in sys.modules
                                                    and self._beside(top))

    def _beside(self, top: str) -> bool:
        found = self._beside_cache.get(top)
        if found is None:
            found = self._beside_cache[top] = locate(self.folder, top) is not None
        return found

    def _import(self, name: str, top: str, fromlist: Any) -> ModuleType:
        top_module = self._top_module(top)
        target = importlib.import_module(self.prefix + name) if name != top else top_module
        if not fromlist:
            return top_module
        items = list(fromlist)
        if "*" in items:  # `from lab import *` imports the submodules its __all__ names
            items.extend(getattr(target, "__all__", ()))
        for item in items:
            # `from lab import filters`: a submodule not imported yet is imported, as Python's
            # own handling of a from-list does
            if item != "*" and not hasattr(target, item) and hasattr(target, "__path__"):
                sub = f"{target.__name__}.{item}"
                try:
                    importlib.import_module(sub)
                except ModuleNotFoundError as exc:
                    if exc.name != sub:
                        raise
        return target

    def _top_module(self, top: str) -> ModuleType:
        real = self.prefix + top
        module = sys.modules.get(real)
        if module is not None:
            return module
        # None: found beside once (owns caches it) and removed since
        file, package = locate(self.folder, top) or (None, self.folder / top)
        if file is None:  # a namespace package: a folder without __init__.py
            spec = importlib.machinery.ModuleSpec(real, None, is_package=True)
            spec.submodule_search_locations = [str(package)]
        else:
            spec = importlib.util.spec_from_file_location(
                real, file,
                submodule_search_locations=None if package is None else [str(package)])
        module = importlib.util.module_from_spec(spec)
        module.__builtins__ = folder_builtins(self.folder)
        sys.modules[real] = module
        try:
            if spec.loader is not None:
                spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[real]
            raise
        return module


class _SubmoduleFinder(importlib.abc.MetaPathFinder):
    """Finds the submodules of a folder's packages (``formation_user_modules_..._lab.filters``)
    where Python would, in the package's ``__path__``, and runs them with the package's
    builtins, so their own imports resolve in the same folder."""

    def find_spec(self, fullname: str, path: Any, target: Any = None):
        if not fullname.startswith(PREFIX):
            return None
        if path is None:
            # importlib.reload of a folder's top module (`importlib.reload(helpers)`) looks
            # its name up again, which no path entry holds: it is the same file, rerun
            old = getattr(target, "__spec__", None)
            if "." in fullname or old is None or old.name != fullname:
                return None
            if old.origin is None or old.loader is None:  # a namespace package
                return old
            spec = importlib.util.spec_from_file_location(
                fullname, old.origin, submodule_search_locations=old.submodule_search_locations)
            if spec is None or spec.loader is None:
                return None
            spec.loader = _WithBuiltins(spec.loader, getattr(target, "__builtins__", None))
            return spec
        if "." not in fullname:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None:
            return spec
        parent = sys.modules.get(fullname.rpartition(".")[0])
        spec.loader = _WithBuiltins(spec.loader, getattr(parent, "__builtins__", None))
        return spec


class _WithBuiltins(importlib.abc.Loader):
    def __init__(self, loader: Any, module_builtins: Any) -> None:
        self.loader = loader
        self.module_builtins = module_builtins

    def create_module(self, spec):
        return self.loader.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        if isinstance(self.module_builtins, dict):
            module.__builtins__ = self.module_builtins
        self.loader.exec_module(module)

    def __getattr__(self, name: str) -> Any:  # get_source, get_filename, ... for tracebacks
        return getattr(self.loader, name)


@contextlib.contextmanager
def plain_names(folder: Path) -> Iterator[None]:
    """While the controller file runs, ``importlib.import_module('helpers')`` is the folder's
    module, the one ``import helpers`` gives. The folder on the import path alone imported a
    second copy under the plain name, which then stayed in ``sys.modules``: a second
    controller folder's ``import helpers`` took it as the process's and flew the first
    folder's helpers, unlogged."""
    finder = _PlainNames(_FolderImport(folder))
    sys.meta_path.insert(0, finder)
    try:
        yield
    finally:
        sys.meta_path.remove(finder)
        for name, module in finder.aliased.items():
            if sys.modules.get(name) is module:
                del sys.modules[name]


class _PlainNames(importlib.abc.MetaPathFinder):
    def __init__(self, folder_import: _FolderImport) -> None:
        self.folder_import = folder_import
        self.aliased: dict[str, ModuleType] = {}

    def find_spec(self, fullname: str, path: Any, target: Any = None):
        top = fullname.partition(".")[0]
        if fullname.startswith(PREFIX) or not self.folder_import.owns(top):
            return None
        module = self.folder_import._top_module(top)
        if fullname != top:
            module = importlib.import_module(self.folder_import.prefix + fullname)
        self.aliased[fullname] = module
        return importlib.util.spec_from_loader(fullname, _Existing(module),
                                               is_package=hasattr(module, "__path__"))


class _Existing(importlib.abc.Loader):
    """Loads a module already imported, under a second name."""

    def __init__(self, module: ModuleType) -> None:
        self.module = module
        self.spec = module.__spec__

    def create_module(self, spec):
        return self.module

    def exec_module(self, module: ModuleType) -> None:
        module.__spec__ = self.spec  # the import set the alias's, which reload would follow


def _install_finder() -> None:
    # The import system is the process's; one finder serves every folder (it keeps nothing:
    # a package's __path__ and builtins say which folder a submodule belongs to).
    if not any(isinstance(f, _SubmoduleFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _SubmoduleFinder())
