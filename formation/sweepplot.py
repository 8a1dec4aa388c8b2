"""``formation plot SWEEP``: figures of a sweep's runs, from its ``sweep.json`` alone.

A robustness study is read as distributions, not as the report's median and worst: how many of
200 seeds came within 12 m, whether a grid's sets differ in their spread or only in one run.
``SWEEP`` is the sweep's ``--out`` folder or its ``sweep.json``. Writes, into ``--out``
(default ``plots/`` in the sweep's folder):

Where sweep.json lists each set's margins (``margins_m``), the minimum separation is drawn
against eps_p (each set's legend counts its runs closer than eps_p) and the steady-state error
against eps_d, as dashed lines.

* ``sweep_outcomes.png`` – how the runs ended (completed, aircraft lost, ...), per parameter
  set;
* ``sweep_distributions.png`` – for the minimum separation, the steady-state error and the join
  time: the fraction of runs at or below each value (an empirical CDF, one line per set), so
  every run shows, the worst at an end; runs that never joined keep the join time's line
  below 1 and are counted in the legend;
* ``sweep_by_set.png`` (a grid of more than one set only) – every run's value per set, with
  the set's median; on a numeric axis when a single parameter varies and its values are
  numbers.

Runs cut short (interrupted, or a user controller that failed) and runs that failed to start
are counted in ``sweep_outcomes`` and left out of the figures' values, as the sweep's own
medians and worsts leave them out. Never imports the simulator.
"""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from formation.errors import ConfigError
from formation.inputfile import InputFileError, check_input
from formation.palette import agent_hex
from formation.plot import figure_extensions
from formation.sweep import CUT_SHORT, finite_number, lost_aircraft, never_happened

FIGURES = ("sweep_outcomes", "sweep_distributions", "sweep_by_set")
SWEEP_FILE = "sweep.json"
# (column, axis label, which end is worse): the three figures the sweep's report prints per set
HEADLINE = (("min_separation_m", "minimum separation [m]", "lower"),
            ("steady_state_error_m", "steady-state error [m]", "higher"),
            ("join_time_s", "join time [s]", "higher"))
# A numeric parameter spanning at least this ratio (all values > 0) is drawn on a log axis:
# a grid over sigma 0.1, 1, 10 crowded its first two sets into one column
LOG_AXIS_RATIO = 100.0
MAX_LEGEND_INSIDE = 6  # sets whose legend fits over a panel
MAX_LABEL_CHARS = 40  # a set's tick label beyond this is cut (a list value can be long)
# Colour of the statuses, fixed so two sweeps' outcome figures compare at a glance
CRASHED = "completed, aircraft lost"  # continue_on_aircraft_loss: the others flew on
STATUS_COLOURS = {"completed": "#4c9f38", CRASHED: "#e67e22", "aircraft_lost": "#c0392b",
                  "controller_failed": "#8e44ad", "interrupted": "#7f8c8d",
                  "error": "#2c3e50"}


@dataclass
class RunSet:
    """The runs of one parameter set: its varying parameters' values and each headline
    figure's values (runs left out: cut short, failed, or no finite value)."""

    parameters: dict[str, Any]
    runs: int = 0
    statuses: dict[str, int] = field(default_factory=dict)
    values: dict[str, list[float]] = field(default_factory=dict)
    never: dict[str, int] = field(default_factory=dict)  # runs in which the event never happened
    margins_m: dict[str, float] = field(default_factory=dict)  # eps_d_m, eps_p_m, ... it flew

    def label(self) -> str:
        """``sigma_m=0.5, loss_probability=0.3``: each parameter by the shortest end of its
        path that no other varying parameter shares (the full paths are the axis's title)."""
        if not self.parameters:
            return "all runs"
        names = short_names(list(self.parameters))
        text = ", ".join(f"{names[k]}={_value_text(v)}" for k, v in self.parameters.items())
        return _literal(text if len(text) <= MAX_LABEL_CHARS
                        else text[:MAX_LABEL_CHARS - 1] + "…")


def _literal(text: str) -> str:
    """``text`` drawn as typed: $...$ is mathtext to matplotlib, and a --set value such as
    ``$\\frac{$`` failed the figure with a traceback from its parser."""
    return text.replace("$", r"\$")


def short_names(paths: list[str]) -> dict[str, str]:
    """Each dotted path's shortest trailing part that tells it from the others
    (``sensors.gps.sigma_m`` -> ``sigma_m``; ``agents.0.gains.kp`` and ``agents.1.gains.kp``
    keep ``0.gains.kp`` and ``1.gains.kp``)."""
    out = {}
    for path in paths:
        parts = path.split(".")
        for n in range(1, len(parts) + 1):
            tail = ".".join(parts[-n:])
            if not any(other != path and (other == tail or other.endswith("." + tail))
                       for other in paths):
                break
        out[path] = tail
    return out


@dataclass
class SweepData:
    scenario: str
    seeds: int
    varying: list[str]          # parameter paths with more than one value, in the sweep's order
    sets: list[RunSet]


def sweep_file(path: Path) -> Path:
    """``path``'s sweep.json: the path itself, or the file in a sweep folder."""
    if path.is_dir():
        target = path / SWEEP_FILE
        if not target.is_file():
            raise ConfigError(f"is a directory without {SWEEP_FILE}: not a flight's log, nor "
                              "the --out of a sweep that has ended (its table is written at "
                              "the end)", source=str(path))
        return target
    if not path.exists():
        raise ConfigError("no such file", source=str(path))
    try:
        check_input(path)
    except InputFileError as exc:
        raise ConfigError(exc.reason, source=str(path)) from None
    return path


def default_out(path: Path) -> Path:
    return sweep_file(path).parent / "plots"


def read_sweep(path: Path) -> SweepData:
    """The runs of a sweep, grouped by parameter set, from its sweep.json."""
    source = sweep_file(path)
    try:
        doc = json.loads(source.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ConfigError("not a sweep.json (not UTF-8 text)", source=str(source)) from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"not a sweep.json: {exc.msg}", source=str(source),
                          line=exc.lineno) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("sweep"), dict) or \
            not isinstance(doc.get("rows"), list):
        raise ConfigError("not a sweep.json (no 'sweep' and 'rows'; written by formation "
                          "sweep)", source=str(source))
    meta, rows = doc["sweep"], doc["rows"]
    # a run number sorts the rows (a text one among numbers was a TypeError)
    if not rows or not all(isinstance(r, dict) and isinstance(r.get("run"), int) and
                           not isinstance(r.get("run"), bool) for r in rows):
        raise ConfigError("holds no runs to plot" if not rows else
                          "a row without its run number", source=str(source), field="rows")
    parameters = meta.get("parameters") or []
    if not isinstance(parameters, list) or not all(
            isinstance(p, dict) and isinstance(p.get("path"), str) and
            isinstance(p.get("values"), list) for p in parameters):
        raise ConfigError("not a list of the --set paths and their values",
                          source=str(source), field="sweep.parameters")
    varying = [p["path"] for p in parameters
               if isinstance(p, dict) and len(p.get("values") or ()) > 1]
    seeds = meta.get("seeds")
    n_seeds = len(seeds) if isinstance(seeds, list) else 0
    margins = meta.get("margins_m") if isinstance(meta.get("margins_m"), list) else []
    sets: dict[str, RunSet] = {}
    for row in sorted(rows, key=lambda r: r["run"]):
        params = {p: row.get(f"set.{p}") for p in varying}
        key = json.dumps(params, sort_keys=True, default=str)
        if key not in sets:
            sets[key] = RunSet(params, margins_m=_margins(margins, row["run"], n_seeds))
        run_set = sets[key]
        run_set.runs += 1
        status = str(row.get("status"))
        # a crash the others flew on after is no plain "completed" (the bar was all green)
        shown = CRASHED if status == "completed" and lost_aircraft(row) else status
        run_set.statuses[shown] = run_set.statuses.get(shown, 0) + 1
        for col, _, _ in HEADLINE:
            values = run_set.values.setdefault(col, [])
            if never_happened(col, row):
                run_set.never[col] = run_set.never.get(col, 0) + 1
                continue
            if status in CUT_SHORT:
                continue
            value = finite_number(row.get(col))
            if value is not None:
                values.append(value)
    return SweepData(scenario=str(meta.get("scenario", "sweep")), seeds=n_seeds,
                     varying=varying, sets=list(sets.values()))


def _margins(margins: list, run: Any, n_seeds: int) -> dict[str, float]:
    """The margins of ``run``'s parameter set: sweep.json lists them per set in grid order,
    ``n_seeds`` runs a set (none in a sweep.json from before they were recorded)."""
    if not n_seeds or not isinstance(run, int) or not 0 <= run // n_seeds < len(margins):
        return {}
    entry = margins[run // n_seeds]
    if not isinstance(entry, dict):
        return {}
    return {k: float(v) for k, v in entry.items() if finite_number(v) is not None}


def _value_text(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def numeric_axis(data: SweepData) -> list[float] | None:
    """Each set's value of the one varying parameter, if there is one and every value is a
    number (a grid over sigma draws at sigma's values); else None (sets side by side)."""
    if len(data.varying) != 1:
        return None
    values = [s.parameters[data.varying[0]] for s in data.sets]
    if all(finite_number(v) is not None for v in values):
        return [float(v) for v in values]
    return None


def axis_scale(values: list[float]) -> str:
    """"log" for positive values spanning LOG_AXIS_RATIO or more, else "linear"."""
    lo, hi = min(values), max(values)
    return "log" if lo > 0 and hi / lo >= LOG_AXIS_RATIO else "linear"


def make_figures(data: SweepData, out_dir: Path, *, svg: bool = False) -> list[Path]:
    import io

    import matplotlib

    matplotlib.use("Agg")  # files only; never a window
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    # every figure is drawn in memory first: one that fails leaves no half-written set behind
    drawn: list[tuple[Path, bytes]] = []
    name = _literal(data.scenario)
    n_runs = sum(s.runs for s in data.sets)
    colour = {id(s): agent_hex(i + 1) for i, s in enumerate(data.sets)}

    def save(fig, stem: str) -> None:
        for ext in figure_extensions(svg):
            buf = io.BytesIO()
            fig.savefig(buf, format=ext, dpi=120)
            drawn.append((out_dir / f"{stem}.{ext}", buf.getvalue()))
        plt.close(fig)

    # 1. outcomes: stacked counts of each status per set
    statuses = sorted({st for s in data.sets for st in s.statuses},
                      key=lambda st: (st != "completed", st))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(data.sets) + 3), 4.5),
                           layout="constrained")
    positions = range(len(data.sets))
    bottom = [0] * len(data.sets)
    for st in statuses:
        counts = [s.statuses.get(st, 0) for s in data.sets]
        ax.bar(positions, counts, bottom=bottom, label=_literal(st.replace("_", " ")),
               color=STATUS_COLOURS.get(st, "#f39c12"))
        bottom = [b + c for b, c in zip(bottom, counts)]
    _set_ticks(ax, data)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("runs")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.set_title(f"{name}: how {n_runs} runs ended")
    save(fig, "sweep_outcomes")

    # 2. distributions: empirical CDF of each headline figure, one line per set
    below = len(data.sets) > MAX_LEGEND_INSIDE   # room under the panels for the legends
    fig, axes = plt.subplots(1, len(HEADLINE), figsize=(
        5 * len(HEADLINE), 4.5 + (0.12 * math.ceil(len(data.sets) / 2) if below else 0.0)),
        layout="constrained")
    for ax, (col, label, worse) in zip(axes, HEADLINE):
        drew = False
        for s in data.sets:
            xs = sorted(s.values.get(col, []))
            never = s.never.get(col, 0)
            total = len(xs) + never
            if total == 0:
                continue
            text = s.label() if len(data.sets) > 1 else f"{len(xs)} runs"
            if never:
                text += f" ({never} never)"
            eps_p = s.margins_m.get("eps_p_m") if col == "min_separation_m" else None
            if eps_p is not None:
                text += f" ({sum(x < eps_p for x in xs)} closer than eps_p)"
            if xs:
                ys = [(i + 1) / total for i in range(len(xs))]
                # a step up at each run's value, from 0 left of the first
                ax.step([xs[0], *xs], [0.0, *ys], where="post", color=colour[id(s)],
                        label=text)
                ax.plot(xs, ys, "o", ms=2.5, color=colour[id(s)])
                drew = True
            else:
                ax.plot([], [], color=colour[id(s)], label=text)
        if not drew:
            ax.text(0.5, 0.5, "no run has a value", ha="center", va="center",
                    transform=ax.transAxes)
        _margin_lines(ax, data, col, colour, vertical=True)
        ax.set_xlabel(label + (" (left: worse)" if worse == "lower" else " (right: worse)"))
        ax.set_ylabel("fraction of runs at or below")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:   # no run of any set: matplotlib warned on stderr
            # beyond a few sets the legend goes below the axes, where it covers no line
            if below:
                ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=7, ncol=2)
            else:
                ax.legend(loc="lower right", fontsize=7)
    fig.suptitle(f"{name}: {n_runs} runs, {data.seeds} seed{'s' if data.seeds != 1 else ''}"
                 + (f", {len(data.sets)} parameter sets" if len(data.sets) > 1 else ""))
    save(fig, "sweep_distributions")

    # 3. per set: every run's value, and the set's median
    if len(data.sets) > 1:
        xs_numeric = numeric_axis(data)
        fig, axes = plt.subplots(1, len(HEADLINE), figsize=(5 * len(HEADLINE), 4.8),
                                 layout="constrained")
        for ax, (col, label, _) in zip(axes, HEADLINE):
            for i, s in enumerate(data.sets):
                x = xs_numeric[i] if xs_numeric is not None else i
                ys = s.values.get(col, [])
                ax.plot([x] * len(ys), ys, "o", ms=3, alpha=0.5, color=colour[id(s)])
                median = set_median(s, col)
                if median is not None:
                    ax.plot([x], [median], "_", ms=18, mew=2.5, color="k")
                if s.never.get(col):
                    text = f"{s.never[col]} never" + (", median never"
                                                      if ys and median is None else "")
                    ax.annotate(text, (x, 1.0), xycoords=("data", "axes fraction"),
                                ha="center", va="bottom", fontsize=7)
            if xs_numeric is not None:
                lo, hi = min(xs_numeric), max(xs_numeric)
                if axis_scale(xs_numeric) == "log":
                    ax.set_xscale("log")
                    ax.set_xlim(lo / 1.5, hi * 1.5)
                else:
                    pad = 0.1 * (hi - lo) or 0.5
                    ax.set_xlim(lo - pad, hi + pad)  # a set with no value still has its place
                ax.set_xlabel(_literal(data.varying[0]))
            else:
                _set_ticks(ax, data)
                ax.set_xlim(-0.5, len(data.sets) - 0.5)
            if not any(s.values.get(col) for s in data.sets):
                ax.text(0.5, 0.5, "no run has a value", ha="center", va="center",
                        transform=ax.transAxes)
            _margin_lines(ax, data, col, colour, vertical=False)
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
        fig.suptitle(f"{name}: every run per parameter set (bar: median)")
        save(fig, "sweep_by_set")

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for p, content in drawn:
        p.write_bytes(content)
        written.append(p)
    return written


# The margin a figure is read against: a separation under eps_p is a near miss, a formation
# error under eps_d is in formation (the seed's §3.2)
MARGIN_OF = {"min_separation_m": "eps_p_m", "steady_state_error_m": "eps_d_m"}


def _margin_lines(ax, data: SweepData, col: str, colour: dict, *, vertical: bool) -> None:
    """The margin of ``col`` as a dashed line: one red line where every set flies the same
    margin, else one in each set's colour."""
    key = MARGIN_OF.get(col)
    values = {id(s): s.margins_m[key] for s in data.sets if key in s.margins_m}
    if not values:
        return
    draw = ax.axvline if vertical else ax.axhline
    if len(set(values.values())) == 1:   # red, as the flight plots draw their margins
        value = next(iter(values.values()))
        draw(value, color="r", ls="--", lw=1.2, label=f"{key[:-2]} = {value:g} m")
        return
    for s in data.sets:
        if id(s) in values:
            draw(values[id(s)], color=colour[id(s)], ls="--", lw=1.0)


def set_median(s: RunSet, col: str) -> float | None:
    """The median of ``col`` over the set's runs, a run in which the event never happened
    counted as later than any (as the sweep's statistics count it); None if that is never."""
    values = s.values.get(col, [])
    if not values:
        return None
    median = statistics.median(values + [math.inf] * s.never.get(col, 0))
    return None if math.isinf(median) else median


def _set_ticks(ax, data: SweepData) -> None:
    if data.varying:
        ax.set_xlabel(_literal("parameter set: " + ", ".join(data.varying)), fontsize=8)
    ax.set_xticks(range(len(data.sets)))
    ax.set_xticklabels([s.label() for s in data.sets],
                       rotation=30 if len(data.sets) > 2 else 0, ha="right"
                       if len(data.sets) > 2 else "center", fontsize=8)


