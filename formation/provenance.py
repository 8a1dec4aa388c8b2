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
import sys
from pathlib import Path
from typing import Iterable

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
    return meta, attachments


def _attach_once(attachments: list[tuple[str, str, bytes]], attached: dict[Path, str],
                 prefix: str, agent_id: int, path: Path, media_type: str) -> None:
    """Attach ``path`` unless already attached: by the name the scenario gives it, numbered by
    the agent if two files share a name."""
    key = path.resolve()
    if key in attached:
        return
    name = f"{prefix}{path.name}"
    if name in attached.values():
        name = f"{prefix}agent{agent_id}-{path.name}"
    attached[key] = name
    attachments.append((name, media_type, path.read_bytes()))
