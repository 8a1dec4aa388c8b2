"""Airframes on disk: find them, check their JSBSim files, load and validate their gains.

An airframe is a folder ``<root>/<name>/`` in JSBSim's layout: ``<name>.xml`` (the model), its
engine and propeller files beside it, and ``gains.yaml``. Shared system files (the inner-loop
autopilot) live in ``<root>/systems/``. Nothing here starts JSBSim: loading an airframe is a
cheap, pure check of its files, so errors surface before any simulation is built.
"""

from __future__ import annotations

import math
import os
import pathlib
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from pydantic import BaseModel, ConfigDict, StrictFloat, StrictInt, ValidationError

from formation.errors import AirframeError, ConfigError, TrimError
from formation.interfaces import FlightLimits, PIDGains
from formation.yamlsrc import load_yaml

ENV_AIRCRAFT_PATH = "FORMATION_AIRCRAFT_PATH"
SYSTEMS_DIRNAME = "systems"
GAINS_FILENAME = "gains.yaml"
AUTOPILOT_GAIN_PREFIX = "autopilot/gains/"

Number = StrictFloat | StrictInt  # "1.0" as a string or true/false is a mistake, not a number


def aircraft_root() -> pathlib.Path:
    """Where airframes live: $FORMATION_AIRCRAFT_PATH, else the repo's ./aircraft, else the
    installed ``formation_aircraft`` package."""
    env = os.environ.get(ENV_AIRCRAFT_PATH)
    if env:
        return pathlib.Path(env).expanduser().resolve()
    repo = pathlib.Path(__file__).resolve().parents[1] / "aircraft"
    if repo.is_dir():
        return repo
    try:
        import formation_aircraft  # installed data package (no __init__.py: a namespace package)

        # __path__ works for regular and namespace packages alike; importlib.resources.files()
        # returns a MultiplexedPath for the latter, which is not a filesystem path
        return pathlib.Path(next(iter(formation_aircraft.__path__))).resolve()
    except (ModuleNotFoundError, StopIteration) as exc:
        raise AirframeError(f"no aircraft directory: set {ENV_AIRCRAFT_PATH}, or install the "
                            "formation_aircraft package") from exc


def root_hint() -> str:
    """Where aircraft_root() came from, for an "unknown airframe" message: the usual cause is a
    shell in which the README's ``export FORMATION_AIRCRAFT_PATH`` was not run."""
    env = os.environ.get(ENV_AIRCRAFT_PATH)
    if not env:
        return f"{ENV_AIRCRAFT_PATH} is not set"
    hint = f"{ENV_AIRCRAFT_PATH}={env}"
    if not pathlib.Path(env).expanduser().is_dir():
        hint += ", which is not a folder"
        if os.pathsep in env:
            # a PATH-like list is the natural guess; the root is also JSBSim's aircraft path,
            # whose systems/ every airframe under it shares, so it is one folder
            hint += (f" (it names one folder, the aircraft root, not a {os.pathsep!r}-separated "
                     "list: put every airframe folder and systems/ in one folder)")
    return hint


def is_installed_copy(path: pathlib.Path) -> bool:
    """Whether ``path`` is, or is inside, the installed ``formation_aircraft`` package
    (site-packages), not the repository's aircraft/ (which an editable install also lists) nor
    a folder of the user's own: a tool must not write there, as the next install replaces it.
    Resolved first: an airframe folder of the user's own root may be a link into the package
    (the README's "copy aerosonde/ranger_ex there too", done with ``ln -s``)."""
    try:
        import formation_aircraft
    except ModuleNotFoundError:
        return False
    repo = (pathlib.Path(__file__).resolve().parents[1] / "aircraft").resolve()
    installed = {pathlib.Path(p).resolve() for p in formation_aircraft.__path__
                 if pathlib.Path(p).is_dir()} - {repo}
    target = path.resolve()
    return any(target == d or target.is_relative_to(d) for d in installed)


def list_airframes(root: pathlib.Path | None = None) -> list[str]:
    """Names of the folders under the root that hold a ``<name>.xml``."""
    base = root if root is not None else aircraft_root()
    if not base.is_dir():
        return []
    return sorted(p.name for p in base.iterdir() if p.is_dir() and (p / f"{p.name}.xml").is_file())


# ----------------------------------------------------------------------------- gains schema

class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _PIDModel(_Strict):
    kp: Number
    ki: Number
    kd: Number
    n_f: Number
    output_min: Number
    output_max: Number


class _OuterModel(_Strict):
    speed: _PIDModel
    turn: _PIDModel


class _LimitsModel(_Strict):
    airspeed_min_mps: Number
    airspeed_max_mps: Number
    cruise_airspeed_mps: Number
    turn_rate_max_rps: Number
    climb_rate_max_mps: Number
    altitude_min_m: Number


class _GainsModel(_Strict):
    inner_loop: dict[str, Number]
    outer_loop: _OuterModel
    limits: _LimitsModel


@dataclass(frozen=True)
class AirframeGains:
    inner_loop: Mapping[str, float]   # gain name -> value, written to autopilot/gains/<name>
    speed: PIDGains
    turn: PIDGains
    limits: FlightLimits


@dataclass(frozen=True)
class Airframe:
    name: str
    directory: pathlib.Path
    gains: AirframeGains
    root: pathlib.Path = pathlib.Path()              # the aircraft root (JSBSim aircraft path)
    model_file: pathlib.Path = pathlib.Path()        # <directory>/<name>.xml
    systems_directory: pathlib.Path = pathlib.Path()  # <root>/systems

    def gain_property(self, gain_name: str) -> str:
        return AUTOPILOT_GAIN_PREFIX + gain_name

    def cruise_trim_error(self, exc: Exception, what: str) -> TrimError:
        """``exc``, a failed trim at the gains file's cruise airspeed, naming that file: the
        speed in the trim's message comes from it (an airframe made heavier than the one its
        gains.yaml was copied from stalls above it). ``what`` starts from that trim."""
        return TrimError(f"{exc}; {what} starts from trim at limits.cruise_airspeed_mps "
                         f"({self.directory / 'gains.yaml'})")


# ----------------------------------------------------------------------------- loading

def load_airframe(name: str, *, gain_overrides: Mapping[str, Any] | None = None,
                  root: pathlib.Path | None = None,
                  gains_file: pathlib.Path | None = None) -> Airframe:
    """Find, check and load an airframe. Raises AirframeError naming the airframe and problem.

    ``gain_overrides`` maps an inner-loop gain name (``"roll_kp"``) or a dotted path into the
    gains file (``"outer_loop.speed.kp"``, ``"limits.airspeed_max_mps"``) to a value; a tuning
    tool uses it to try gains without writing files. Unknown names are errors, as in the file.
    ``gains_file`` is read instead of ``<directory>/gains.yaml``: a tool checks a file it is
    about to put in place.
    """
    base = (root if root is not None else aircraft_root()).resolve()
    directory = base / name
    model_file = directory / f"{name}.xml"
    if not name or "/" in name or os.sep in name or not model_file.is_file():
        raise unknown_airframe_error(name, root)
    systems_dir = base / SYSTEMS_DIRNAME
    model = _parse_xml(name, model_file)
    _check_model(name, model, model_file, directory, systems_dir)
    declared = _declared_gains(name, model, systems_dir)
    gains = _load_gains(name, gains_file or directory / GAINS_FILENAME, declared,
                        gain_overrides or {})
    return Airframe(name=name, directory=directory, gains=gains, root=base,
                    model_file=model_file, systems_directory=systems_dir)


def unknown_airframe_error(name: str, root: pathlib.Path | None = None) -> AirframeError:
    """The error for an airframe ``name`` that is not a folder NAME holding NAME.xml under the
    aircraft root (``root``, else :func:`aircraft_root`, whose source it then names): what to
    set and what to name. One wording for every command and the scenario loader, whose user
    meets the same causes (a shell without the export, a path, the root set one folder too
    deep)."""
    base = (root if root is not None else aircraft_root()).resolve()
    directory = base / name
    model_file = directory / f"{name}.xml"
    known = ", ".join(list_airframes(base)) or "none"
    hint = f"; {root_hint()}" if root is None else ""
    if name and ("/" in name or os.sep in name):
        # a path joined to the root names no file of it ("no /x.xml" for "/x"), and the
        # way to fly a folder of one's own is the root, which the message did not say
        return AirframeError(f"unknown airframe {name!r}: {_path_hint(name, base)}{hint}; "
                             f"known airframes: {known}", source=name)
    if (base / f"{base.name}.xml").is_file():
        hint += (f"; {base} is itself an airframe folder: the aircraft root is the folder "
                 f"holding the airframe folders and systems/ ({base.parent})")
    return AirframeError(f"unknown airframe {name!r} (no {model_file}{hint}); known airframes: "
                         f"{known}", source=str(directory))


def _path_hint(name: str, base: pathlib.Path) -> str:
    """What to do about an airframe given as a path (``/tmp/x/myplane``, or ``myplane/`` from
    a shell's completion): airframes are named, and looked up under the aircraft root."""
    folder = pathlib.Path(name).expanduser()
    if folder.name and (folder / f"{folder.name}.xml").is_file():
        parent = folder.resolve().parent
        if parent == base:
            return f"an airframe is named, not given as a path: name it {folder.name!r}"
        return (f"an airframe is named, not given as a path: set {ENV_AIRCRAFT_PATH}={parent} "
                f"(the folder holding it and systems/) and name it {folder.name!r}")
    return f"an airframe is named by its folder under the aircraft root {base}, not by a path"


def _parse_xml(airframe: str, path: pathlib.Path) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as exc:
        line = exc.position[0] if getattr(exc, "position", None) else None
        raise AirframeError(f"airframe {airframe!r}: malformed XML: {exc}", source=str(path),
                            line=line) from None
    except OSError as exc:
        raise AirframeError(f"airframe {airframe!r}: cannot read: {exc}", source=str(path)) from None


def _line_of(path: pathlib.Path, needle: str) -> int | None:
    """The line of ``needle``'s first occurrence in ``path`` (ElementTree keeps no line
    numbers, and an error about an element the file writes once is found by its text)."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    at = text.find(needle)
    return None if at < 0 else text.count("\n", 0, at) + 1


def _find_file(directory: pathlib.Path, stem: str) -> pathlib.Path | None:
    for candidate in (directory / f"{stem}.xml", directory / "Engines" / f"{stem}.xml"):
        if candidate.is_file():
            return candidate
    return None


def _check_model(airframe: str, model: ET.Element, model_file: pathlib.Path,
                 directory: pathlib.Path, systems_dir: pathlib.Path) -> None:
    """What JSBSim would only report as a log line (or act on silently) is an error here."""
    if model.tag != "fdm_config":
        raise AirframeError(f"airframe {airframe!r}: root element is <{model.tag}>, expected "
                            "<fdm_config>", source=str(model_file))
    for tag in ("metrics", "mass_balance", "aerodynamics", "propulsion"):
        if model.find(tag) is None:
            raise AirframeError(f"airframe {airframe!r}: missing <{tag}>", source=str(model_file))
    _check_inertia(airframe, model.find("mass_balance"), model_file)
    _check_empty_weight(airframe, model.find("mass_balance"), model_file)
    # Sockets and log files would open inside every instance of a fleet.
    for tag in ("output", "input"):
        if model.find(tag) is not None:
            raise AirframeError(f"airframe {airframe!r}: remove the <{tag}> block (the simulator "
                                "does its own logging and takes no external input)",
                                source=str(model_file))
    for engine in model.iter("engine"):
        for elem in (engine, engine.find("thruster")):
            if elem is None or not elem.get("file"):
                continue
            found = _find_file(directory, elem.get("file"))
            if found is None:
                raise AirframeError(f"airframe {airframe!r}: {elem.tag} file "
                                    f"{elem.get('file')!r} not found in {directory}",
                                    source=str(model_file),
                                    line=_line_of(model_file, f'"{elem.get("file")}"'),
                                    field=elem.tag)
            _parse_xml(airframe, found)
    for system in model.iter("system"):
        if system.get("file"):
            found = _find_file(directory, system.get("file")) or _system_path(systems_dir, system.get("file"))
            if found is None:
                raise AirframeError(f"airframe {airframe!r}: system file {system.get('file')!r} "
                                    f"not found in {directory} or {systems_dir}",
                                    source=str(model_file),
                                    line=_line_of(model_file, f'"{system.get("file")}"'),
                                    field="system")
            _parse_xml(airframe, found)


# JSBSim's two inertia units, in kg m^2 per unit
_INERTIA_UNITS = {"KG*M2": 1.0, "SLUG*FT2": 1.3558179483314003}


def inertia_tensor_kgm2(mass_balance: ET.Element) -> list[list[float]]:
    """The empty aircraft's inertia tensor (kg m^2, body axes) from ``<mass_balance>``, laid out
    as JSBSim lays it out: a missing element is 0, the unit attribute defaults to SLUG*FT2, and
    the products are negated unless ``negated_crossproduct_inertia="false"`` (the file then gives
    the integrals x y dm, x z dm, y z dm themselves). Raises ValueError on a non-number."""
    values: dict[str, float] = {}
    for key in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz"):
        elem = mass_balance.find(key)
        if elem is None:
            values[key] = 0.0
            continue
        unit = elem.get("unit", "SLUG*FT2")
        if unit not in _INERTIA_UNITS:
            raise ValueError(f"<{key}> unit {unit!r} is not one of {', '.join(_INERTIA_UNITS)}")
        try:
            values[key] = float((elem.text or "").strip()) * _INERTIA_UNITS[unit]
        except ValueError:
            raise ValueError(f"<{key}> is not a number: {(elem.text or '').strip()!r}") from None
    sign = -1.0 if mass_balance.get("negated_crossproduct_inertia", "true") == "false" else 1.0
    xy, xz, yz = (sign * values[k] for k in ("ixy", "ixz", "iyz"))
    return [[values["ixx"], xy, xz], [xy, values["iyy"], yz], [xz, yz, values["izz"]]]


def _check_inertia(airframe: str, mass_balance: ET.Element, model_file: pathlib.Path) -> None:
    """An inertia no rigid body has is refused. JSBSim flies any tensor, but I_zz above
    I_xx + I_yy (which Roskam's radii of gyration give when they are picked one at a time) means
    negative mass somewhere, and the yaw and roll dynamics follow from it."""
    line = _line_of(model_file, "<mass_balance")
    try:
        tensor = np.array(inertia_tensor_kgm2(mass_balance))
    except ValueError as exc:
        raise AirframeError(f"airframe {airframe!r}: <mass_balance> {exc}", source=str(model_file),
                            line=line, field="mass_balance") from None
    if not np.all(np.isfinite(tensor)):
        raise AirframeError(f"airframe {airframe!r}: <mass_balance> inertia is not finite",
                            source=str(model_file), line=line, field="mass_balance")
    principal = sorted(float(x) for x in np.linalg.eigvalsh(tensor))
    small, middle, large = principal
    # the relative allowance admits a flat plate (I_zz = I_xx + I_yy) written to 6 digits
    if small <= 0.0 or large > (small + middle) * (1.0 + 1e-5):
        moments = ", ".join(f"{x:.6g}" for x in principal)
        why = ("a principal moment is not positive" if small <= 0.0 else
               f"the largest exceeds the sum of the other two, {small + middle:.6g}")
        raise AirframeError(f"airframe {airframe!r}: <mass_balance> inertia is not a rigid "
                            f"body's: principal moments {moments} kg m^2, and {why} (for any "
                            "body I_xx + I_yy - I_zz = 2 integral(z^2 dm) >= 0, and likewise "
                            "about the other axes)", source=str(model_file), line=line,
                            field="mass_balance")


# the units JSBSim converts an <emptywt> from (to LBS); it refuses any other, in words of its
# own on stdout
_WEIGHT_UNITS = ("LBS", "KG", "SLUG", "N")


def _check_empty_weight(airframe: str, mass_balance: ET.Element, model_file: pathlib.Path) -> None:
    """A missing, non-positive or non-numeric ``<emptywt>`` is refused: JSBSim flies a massless
    aircraft, printing thousands of "Attempt to divide by zero" lines, and the trim that then
    fails blamed the gains file's cruise airspeed."""
    elem = mass_balance.find("emptywt")
    line = _line_of(model_file, "<emptywt") or _line_of(model_file, "<mass_balance")
    if elem is None:
        raise AirframeError(f"airframe {airframe!r}: <mass_balance> has no <emptywt> (the empty "
                            'mass, e.g. <emptywt unit="KG"> 2.8 </emptywt>)',
                            source=str(model_file), line=line, field="mass_balance.emptywt")
    unit = elem.get("unit", "LBS")
    text = (elem.text or "").strip()
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    # the mass may sit in point masses instead (a valid JSBSim model): then 0 is fine
    carried = any(_positive((p.findtext("weight") or "").strip())
                  for p in mass_balance.iter("pointmass"))
    if (unit not in _WEIGHT_UNITS or not math.isfinite(value) or value < 0.0
            or (value == 0.0 and not carried)):
        why = (f"unit {unit!r} is not one of {', '.join(_WEIGHT_UNITS)}"
               if unit not in _WEIGHT_UNITS else
               f"{text!r} is not a positive number" + ("" if carried else
                                                       " (and no <pointmass> has weight)"))
        raise AirframeError(f"airframe {airframe!r}: <emptywt> {why}", source=str(model_file),
                            line=line, field="mass_balance.emptywt")


def _positive(text: str) -> bool:
    try:
        return float(text) > 0.0
    except ValueError:
        return False


def _system_path(systems_dir: pathlib.Path, stem: str) -> pathlib.Path | None:
    path = systems_dir / f"{stem}.xml"
    return path if path.is_file() else None


def _declared_gains(airframe: str, model: ET.Element, systems_dir: pathlib.Path) -> list[str]:
    """The gain names the autopilot declares: every <property> under autopilot/gains/."""
    names: list[str] = []
    sources = [model]
    for system in model.iter("system"):
        stem = system.get("file")
        if stem:
            path = _system_path(systems_dir, stem)
            if path is not None:
                sources.append(ET.parse(path).getroot())
    for src in sources:
        for prop in src.iter("property"):
            text = (prop.text or "").strip()
            if text.startswith(AUTOPILOT_GAIN_PREFIX):
                names.append(text[len(AUTOPILOT_GAIN_PREFIX):])
    # a gain is declared once and read again wherever the autopilot uses it: one name each,
    # or the "known:" list of an error repeats half of them
    names = list(dict.fromkeys(names))
    if not names:
        raise AirframeError(f"airframe {airframe!r}: no autopilot gains declared; include "
                            '<system file="formation_autopilot"/>')
    return names


def _line_for(lines: dict[tuple[str, ...], int], loc: tuple[Any, ...]) -> int | None:
    loc = tuple(str(x) for x in loc)
    while loc:
        if loc in lines:
            return lines[loc]
        loc = loc[:-1]
    return lines.get(())


def _apply_overrides(airframe: str, raw: dict[str, Any], overrides: Mapping[str, Any],
                     declared: list[str], source: str) -> None:
    for key, value in overrides.items():
        parts = key.split(".") if "." in key else ["inner_loop", key]
        if parts[0] == "inner_loop" and parts[-1] not in declared:
            raise AirframeError(f"airframe {airframe!r}: override of unknown inner-loop gain "
                                f"{parts[-1]!r}", source=source, field=key)
        node = raw
        for part in parts[:-1]:
            nxt = node.get(part) if isinstance(node, dict) else None
            if not isinstance(nxt, dict):
                raise AirframeError(f"airframe {airframe!r}: override {key!r} does not name a "
                                    "gains field", source=source, field=key)
            node = nxt
        node[parts[-1]] = value


def _load_gains(airframe: str, path: pathlib.Path, declared: list[str],
                overrides: Mapping[str, Any]) -> AirframeGains:
    source = str(path)
    # The scenario loader's reader: a duplicate key is an error (PyYAML keeps the last one
    # silently, so the line the user edited could be the one ignored, and `tune --write`
    # edited the first), and aliases, size and depth are bounded.
    try:
        doc = load_yaml(path)
    except AirframeError:
        raise
    except ConfigError as exc:
        raise AirframeError(f"airframe {airframe!r}: gains file: {exc.message}", source=source,
                            line=exc.line, field=exc.field) from None
    raw = doc.data
    if not isinstance(raw, dict):
        raise AirframeError(f"airframe {airframe!r}: gains file must be a mapping", source=source)
    lines = {tuple(str(p) for p in k): v for k, v in doc.lines.items()}
    _apply_overrides(airframe, raw, overrides, declared, source)
    try:
        model = _GainsModel.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        # pydantic tags each member of the Number union onto the location: drop the tags
        loc = tuple(x for x in err["loc"] if x not in ("float", "int"))
        kind = err["type"]
        if kind == "missing":
            msg = "missing key"
        elif kind == "extra_forbidden":
            msg = "unknown key"
        elif len(loc) < len(err["loc"]):
            msg = f"must be a number, got {err.get('input')!r}"
        else:
            msg = f"{err['msg']} (got {err.get('input')!r})"
        raise AirframeError(f"airframe {airframe!r}: {msg}", source=source,
                            line=_line_for(lines, loc),
                            field=".".join(str(x) for x in loc)) from None
    inner = dict(model.inner_loop)
    for gain in inner:
        if gain not in declared:
            raise AirframeError(f"airframe {airframe!r}: unknown key (the autopilot declares no "
                                f"gain {gain!r}; known: {', '.join(sorted(declared))})",
                                source=source, line=_line_for(lines, ("inner_loop", gain)),
                                field=f"inner_loop.{gain}")
    for gain in declared:
        if gain not in inner:
            raise AirframeError(f"airframe {airframe!r}: missing key (the autopilot needs it)",
                                source=source, line=_line_for(lines, ("inner_loop",)),
                                field=f"inner_loop.{gain}")
    for dotted, value in _all_numbers(raw):
        try:
            finite, shown = math.isfinite(float(value)), value
        except OverflowError:   # an integer beyond any float: float() raises, not inf
            finite, shown = False, "an integer too large for a float"
        if not finite:
            raise AirframeError(f"airframe {airframe!r}: not a finite number ({shown})",
                                source=source, line=_line_for(lines, tuple(dotted.split("."))),
                                field=dotted)
    # A negative or zero limit is a typo, not a setting: the autopilot and the controllers
    # clip against it (a negative turn-rate limit inverts every turn command) and no check
    # downstream names the file.
    positive = [(f"inner_loop.{g}", v) for g, v in inner.items()
                if "_max_" in g or g.endswith("_filter_rps")]
    positive += [(f"outer_loop.{ch}.n_f", getattr(model.outer_loop, ch).n_f)
                 for ch in ("speed", "turn")]
    positive += [(f"limits.{k}", getattr(model.limits, k))
                 for k in ("airspeed_min_mps", "turn_rate_max_rps", "climb_rate_max_mps")]
    for dotted, value in positive:
        if not value > 0:
            raise AirframeError(f"airframe {airframe!r}: must be positive, got {value}",
                                source=source, line=_line_for(lines, tuple(dotted.split("."))),
                                field=dotted)
    if not model.limits.altitude_min_m >= 0:
        raise AirframeError(f"airframe {airframe!r}: must not be negative (height above the "
                            f"origin), got {model.limits.altitude_min_m}", source=source,
                            line=_line_for(lines, ("limits", "altitude_min_m")),
                            field="limits.altitude_min_m")
    lim = model.limits
    if not lim.airspeed_min_mps < lim.cruise_airspeed_mps < lim.airspeed_max_mps:
        raise AirframeError(f"airframe {airframe!r}: need airspeed_min < cruise < airspeed_max",
                            source=source, line=_line_for(lines, ("limits",)), field="limits")
    for channel in ("speed", "turn"):
        pid = getattr(model.outer_loop, channel)
        if not pid.output_min < pid.output_max:
            raise AirframeError(f"airframe {airframe!r}: output_min must be below output_max",
                                source=source, line=_line_for(lines, ("outer_loop", channel)),
                                field=f"outer_loop.{channel}")
    return AirframeGains(
        inner_loop={k: float(v) for k, v in inner.items()},
        speed=PIDGains(**{k: float(v) for k, v in model.outer_loop.speed.model_dump().items()}),
        turn=PIDGains(**{k: float(v) for k, v in model.outer_loop.turn.model_dump().items()}),
        limits=FlightLimits(**{k: float(v) for k, v in lim.model_dump().items()}),
    )


def _all_numbers(raw: Any, prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    if isinstance(raw, dict):
        for k, v in raw.items():
            out.extend(_all_numbers(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(raw, (int, float)) and not isinstance(raw, bool):
        out.append((prefix, raw))
    return out
