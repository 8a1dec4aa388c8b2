"""What a run was made from, for its log: so a figure shown from a log can be traced to the
inputs that made it, after the scenario, a policy or an airframe's gains have been edited
(``formation tune --write``, a re-solved policy) or the files have gone.

The log's ``run`` metadata gets the software versions and a SHA-256 of every input file the
flight read; the scenario that flew (after ``--seed``, ``--duration`` and sweep ``--set``
overrides, which the file does not show), each policy file and each user controller's Python
file (``type: python`` with a ``FILE.py:NAME`` factory) are attached whole. Paths are
given as the scenario names them, never absolute, so the same inputs give the same log bytes
in any folder or on any machine.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path
from typing import Iterable

# stdlib alone, no cycle: the import's own resolution of a name beside the controller, so
# the log lists the files the import ran
from formation.control.folderimport import module_files, module_prefix

SCENARIO_ATTACHMENT = "scenario.json"
POLICY_ATTACHMENT_PREFIX = "policies/"
CONTROLLER_ATTACHMENT_PREFIX = "controllers/"


def file_sha256(path: Path) -> str:
    """The file's plain SHA-256, as ``sha256sum`` prints it."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def files_sha256(paths: Iterable[Path], base: Path) -> str:
    """One SHA-256 of several files: each one's path relative to ``base``, a NUL, its plain
    SHA-256 and a newline, in the given order (what ``sha256sum`` lists, names first)."""
    h = hashlib.sha256()
    for p in paths:
        h.update(f"{p.relative_to(base)}\0{file_sha256(p)}\n".encode())
    return h.hexdigest()


def airframe_files(airframe) -> list[Path]:
    """The files JSBSim and the gains loader read for ``airframe``: its XML files (model,
    engine, propeller), its gains.yaml and the shared systems, in a fixed order.

    The XML files of its subfolders too: JSBSim finds an engine or propeller in ``Engines/``
    (and the loader accepts it there), a system in ``Systems/``, and a ``file=`` may name a
    subfolder. Listing the folder alone left such a file out of the log's airframe hash and
    out of :class:`formation.fdm.TrimCache`'s key: an edited ``Engines/`` motor flew the
    trim of the motor before the edit."""
    directory = airframe.directory
    own = sorted(p for p in directory.rglob("*.xml") if p.is_file())
    gains = directory / "gains.yaml"
    if gains.is_file():
        own = sorted([*own, gains])
    shared = sorted(airframe.systems_directory.glob("*.xml")) \
        if airframe.systems_directory.is_dir() else []
    return own + shared


def policy_paths(scenario, agent_ids=None) -> dict[int, Path]:
    """Agent id -> the policy path as ``scenario`` gives it, of the agents whose controller
    has one (of ``agent_ids`` only, if given): :func:`run_provenance`'s ``policies``."""
    return {spec.id: spec.controller.policy for spec in scenario.agents
            if (agent_ids is None or spec.id in agent_ids)
            and getattr(spec.controller, "policy", None) is not None}


def run_provenance(loaded, airframes: dict[str, object],
                   policies: dict[int, Path]) -> tuple[dict[str, str], list[tuple[str, str, bytes]]]:
    """(metadata entries, attachments as (name, media type, bytes)) of one run.

    ``airframes``: name -> Airframe of every airframe flown; ``policies``: agent id -> the
    policy path as the scenario gives it (resolved against the scenario's folder here)."""
    import jsbsim

    from formation import __version__
    from formation.control.config import resolve_policy_path

    meta = {"formation_version": __version__, "jsbsim_version": jsbsim.__version__,
            "scenario_file": loaded.path.name,
            "scenario_file_sha256": file_sha256(loaded.path)}
    for name in sorted(airframes):
        af = airframes[name]
        meta[f"airframe_{name}_sha256"] = files_sha256(airframe_files(af), af.root)
    scenario_json = json.dumps(loaded.scenario.model_dump(mode="json"), indent=1,
                               sort_keys=True).encode()
    attachments = [(SCENARIO_ATTACHMENT, "application/json", scenario_json)]
    attached: dict[Path, str] = {}
    for aid in sorted(policies):
        given = policies[aid]
        path = resolve_policy_path(given, loaded.base_dir)
        meta[f"policy_agent{aid}"] = f"{given} sha256:{file_sha256(path)}"
        _attach_once(attachments, attached, POLICY_ATTACHMENT_PREFIX, aid, path,
                     "application/json")
    meta_c, attachments_c = _controller_files(loaded)
    return {**meta, **meta_c}, attachments + attachments_c


def _controller_files(loaded) -> tuple[dict[str, str], list[tuple[str, str, bytes]]]:
    """Metadata and attachments of the user controllers' files (a ``MODULE:NAME`` factory's
    module is named with its file's hash where it has one)."""
    import importlib

    from formation.control.plugin import factory_file

    meta: dict[str, str] = {}
    attachments: list[tuple[str, str, bytes]] = []
    attached: dict[Path, str] = {}
    for spec in loaded.scenario.agents:
        if spec.controller.type != "python":
            continue
        factory = spec.controller.factory
        path = factory_file(factory, loaded.base_dir)
        if path is None:  # imported already when the controller was built
            target, _, name = factory.rpartition(":")
            module = importlib.import_module(target)
            # The file that defines the factory: a package re-exporting it from a submodule
            # (labpkg:Ctl, defined in labpkg/impl.py) had its __init__.py's hash logged, which
            # an edit of the code that flew left unchanged.
            defined_in = sys.modules.get(getattr(getattr(module, name, None), "__module__", None)
                                         or "", module)
            file = getattr(defined_in, "__file__", None)
            digest = f" sha256:{file_sha256(Path(file))}" if file else ""
            meta[f"controller_agent{spec.id}"] = f"{factory}{digest}"
            continue
        meta[f"controller_agent{spec.id}"] = f"{factory} sha256:{file_sha256(path)}"
        _attach_once(attachments, attached, CONTROLLER_ATTACHMENT_PREFIX, spec.id, path,
                     "text/x-python")
        folder = path.resolve().parent
        modules = controller_modules(path)
        if modules:
            meta[f"controller_agent{spec.id}_modules"] = ", ".join(
                f"{m.relative_to(folder).as_posix()} sha256:{file_sha256(m)}" for m in modules)
        for m in modules:
            _attach_once(attachments, attached, CONTROLLER_ATTACHMENT_PREFIX, spec.id, m,
                         "text/x-python", shown=m.relative_to(folder).as_posix())
    return meta, attachments


def controller_modules(path: Path) -> list[Path]:
    """The Python files beside a controller file that it imports, directly or through one
    another (``import helpers``, ``from lab.filters import Kalman``: ``helpers.py``,
    ``lab/__init__.py``, ``lab/filters.py``), sorted by path.

    Found by reading the files' import statements, not by what the process has imported: a
    sweep worker holds the modules of every run it flew, and the same run flown alone must log
    the same files. An import inside a function counts (it runs when the function does); a
    name the process has already imported from elsewhere (the standard library's ``json``) is
    what Python gives, whatever file of that name is beside the controller. ``importlib``
    calls are not seen."""
    folder = path.resolve().parent
    found: set[Path] = set()
    todo = [path.resolve()]
    while todo:
        source = todo.pop()
        for name in _imported_names(source, folder):
            names = [name]
            if name.endswith(".*"):  # `from lab import *`: the submodules __all__ names
                package = name[:-2]
                files = _beside(package, folder)
                init = files[-1] if files and files[-1].name == "__init__.py" else None
                names = [f"{package}.{sub}" for sub in _all_names(init)] if init else []
            for target in (t for n in names for t in _beside(n, folder)):
                if target not in found:
                    found.add(target)
                    todo.append(target)
    found.discard(path.resolve())
    return sorted(found)


def _imported_names(source: Path, folder: Path) -> list[str]:
    """Dotted module names ``source`` imports (a ``from X import y`` names both ``X`` and
    ``X.y``: ``y`` may be a submodule). Relative imports are resolved within ``folder``."""
    import ast

    try:
        tree = ast.parse(source.read_bytes(), filename=str(source))
    except (SyntaxError, ValueError, OSError):  # it was imported, so this is a race: skip
        return []
    package = source.parent.relative_to(folder).parts  # () for the folder's own files
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                up = len(package) - (node.level - 1)
                if up < 0:
                    continue
                base = ".".join([*package[:up], *(node.module.split(".") if node.module
                                                   else ())])
            else:
                base = node.module or ""
            if base:
                names.append(base)
            names.extend((f"{base}.{alias.name}" if base else alias.name)
                         if alias.name != "*" else f"{base}.*"
                         for alias in node.names if base or alias.name != "*")
    return names


def _all_names(init: Path) -> list[str]:
    """The names a package's ``__init__.py`` lists in a literal ``__all__``."""
    import ast

    try:
        tree = ast.parse(init.read_bytes(), filename=str(init))
    except (SyntaxError, ValueError, OSError):
        return []
    names: list[str] = []
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__"
                                                for t in node.targets):
            try:
                value = ast.literal_eval(node.value)
            except ValueError:
                continue
            names = [n for n in value if isinstance(n, str)] if isinstance(
                value, (list, tuple)) else names
    return names


def _beside(name: str, folder: Path) -> list[Path]:
    """The files beside the controller that importing ``name`` runs: each package's
    ``__init__.py`` on the way and the module itself; none if ``name`` is not there or the
    process has its top package from elsewhere."""
    top = name.partition(".")[0]
    loaded = sys.modules.get(top)
    # The folder's own module, imported before the process had the name (a lab's wave.py):
    # the controller flies it even once a library imports the standard library's wave
    if loaded is not None and module_prefix(folder) + top not in sys.modules:
        # The process's module flies, as folderimport gives it, unless it is the folder's
        # file under its plain name. Where it came from is its file or, for a namespace
        # package, its folders; a built-in module (time, sys) has neither and is not the
        # lab's time.py, which was listed as if the process had no time.
        file = getattr(loaded, "__file__", None)
        places = [file] if file else list(getattr(loaded, "__path__", None) or ())
        # as imported (a helpers.py beside the controller that links to a shared copy
        # elsewhere is the lab's file, imported by its name here) or resolved (imported
        # first through a link to the controller's folder)
        if not any(Path(os.path.abspath(p)).is_relative_to(folder)
                   or Path(p).resolve().is_relative_to(folder) for p in places):
            return []
    files = module_files(folder, name)
    # A controller at the root of this project's checkout has the formation package beside
    # it: the log names the project's version already, and its every module
    # (through one another's imports) attached to each log was not the lab's code.
    return [f for f in files if not f.resolve().is_relative_to(_PROJECT)]


_PROJECT = Path(__file__).resolve().parent   # the formation package's own folder


def _attach_once(attachments: list[tuple[str, str, bytes]], attached: dict[Path, str],
                 prefix: str, agent_id: int, path: Path, media_type: str,
                 shown: str | None = None) -> None:
    """Attach ``path`` unless already attached: by the name the scenario gives it (or
    ``shown``), numbered by the agent if two files share a name."""
    key = path.resolve()
    if key in attached:
        return
    shown = shown or path.name
    name = f"{prefix}{shown}"
    if name in attached.values():
        name = f"{prefix}agent{agent_id}-{shown}"
    attached[key] = name
    attachments.append((name, media_type, path.read_bytes()))
