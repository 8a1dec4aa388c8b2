"""``formation plot LOG.mcap``: static figures of one flight, from its MCAP log alone.

Reads only the log (never imports the simulator): the numeric channels ``/uavN/state``,
``/reference/state`` and ``/fleet/state`` and the ``run``/``formation`` metadata. Writes, into
``--out`` (default ``LOG_plots/`` next to the log):

* ``trajectories.png`` – top view (east/north, m) of every aircraft and the reference, with a
  mark every 10 s of flight;
* ``formation_error.png`` – distance of each aircraft to its formation point (m), with eps_d;
* ``separation.png`` – pairwise distances between aircraft (m), with the eps_p line (beyond
  ``MAX_NAMED_PAIRS`` pairs the closest are named, the others grey);
* ``decision.png`` – observation, action and selector of each aircraft, and the global state;
* ``reference.png`` – reference speed (m/s) and heading (deg).

``--svg`` writes SVG files as well. ``formation plot SWEEP`` (a sweep's folder or its
``sweep.json``) draws a sweep's runs instead: :mod:`formation.sweepplot`.
"""

from __future__ import annotations

import argparse
import math
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

from formation.errors import EXIT_OK, ConfigError
from formation.outputs import folder_path
from formation.palette import agent_hex

MARK_EVERY_S = 10.0
# Samples further apart than this many times a series' usual period are a gap (a chunk that
# `formation repair` skipped): the line breaks there instead of crossing the lost time
GAP_FACTOR = 3.0
MAX_NAMED_PAIRS = 10  # separation.png names (colours) at most this many pairs: the closest
MAX_LEGEND_INSIDE = 6  # legend entries drawn over the axes; beyond, the legend goes beside them
FIGURES = ("trajectories", "formation_error", "separation", "decision", "reference")
_AGENT_TOPIC = re.compile(r"^/uav(\d+)/state$")


@dataclass
class Series:
    """Columns of one numeric channel: log time (s from the first message) and fields."""

    time_s: list[float] = field(default_factory=list)
    values: dict[str, list[float]] = field(default_factory=dict)

    def add(self, t: float, row: dict[str, float]) -> None:
        n = len(self.time_s)
        self.time_s.append(t)
        for k, v in row.items():
            col = self.values.get(k)
            if col is None:
                col = self.values[k] = [math.nan] * n
            col.append(v)
        for k, col in self.values.items():
            if len(col) == n:  # field absent from this message
                col.append(math.nan)

    def get(self, name: str) -> list[float] | None:
        return self.values.get(name)


@dataclass
class FlightData:
    agents: dict[int, Series]
    reference: Series
    fleet: Series
    metadata: dict[str, dict[str, str]]
    start_ns: int

    def eps(self, name: str) -> float | None:
        for record in ("formation", "run"):
            v = self.metadata.get(record, {}).get(name)
            if v is not None:
                try:
                    return float(v)
                except ValueError:
                    pass
        return None


def read_flight(path: Path) -> FlightData:
    """Numeric channels and metadata of a flight log (indexed or not)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from zstandard import ZstdError

    from formation.foxglove_pb import DoubleRecordDecoder

    from formation.repair import check_readable_log

    check_readable_log(path)
    with open(path, "rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise ConfigError("not an MCAP file", source=str(path))
    agents: dict[int, Series] = {}
    reference, fleet = Series(), Series()
    decoders: dict[int, DoubleRecordDecoder] = {}
    metadata: dict[str, dict[str, str]] = {}
    start_ns: int | None = None
    wanted = ("/reference/state", "/fleet/state")
    try:
        with open(path, "rb") as f:
            # CRCs checked: a damaged chunk that still decompresses otherwise gave figures of
            # wrong numbers without a word.
            reader = make_reader(f, validate_crcs=True)
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                topic = channel.topic
                m = _AGENT_TOPIC.match(topic)
                if m is None and topic not in wanted:
                    continue
                if schema is None or schema.encoding != "protobuf":
                    continue
                dec = decoders.get(schema.id)
                if dec is None:
                    dec = decoders[schema.id] = DoubleRecordDecoder(schema.name, schema.data)
                if start_ns is None:
                    start_ns = message.log_time
                t = (message.log_time - start_ns) / 1e9
                row = dec.decode(message.data)
                if m is not None:
                    agents.setdefault(int(m.group(1)), Series()).add(t, row)
                elif topic == "/reference/state":
                    reference.add(t, row)
                else:
                    fleet.add(t, row)
            try:
                metadata = {r.name: dict(r.metadata) for r in reader.iter_metadata()}
            except (McapError, ValueError):
                metadata = {}  # a truncated file has no metadata index
    except (McapError, ValueError, EOFError, OSError, struct.error, OverflowError, ZstdError,
            RuntimeError, KeyError, IndexError) as exc:
        # A cut file fails in the reader wherever the cut fell: a seek before the start when
        # it is shorter than a footer (OSError), a short field (struct.error), a short record.
        # Damaged bytes fail a chunk's decompression (ZstdError; lz4: RuntimeError) or CRC, or
        # give an index or message field that points nowhere (KeyError, IndexError,
        # OverflowError).
        raise ConfigError(f"cannot read log: {type(exc).__name__}: {exc} (a killed run or a "
                          "damaged file? try `formation repair`)", source=str(path)) from exc
    if not agents:
        raise ConfigError("no /uavN/state channels in this log", source=str(path))
    return FlightData(dict(sorted(agents.items())), reference, fleet, metadata, start_ns or 0)


def agent_colours(data: FlightData) -> dict[int, str]:
    """Each aircraft's colour in every figure: the one the log gives it in Foxglove
    (:mod:`formation.palette`, by its place in the scenario's ``agents``, which the log's
    ``run`` metadata records), so uav1 is the same colour in a figure and in the 3D and Map
    panels. A log without that record (cut before its summary) is coloured in id order."""
    listed = data.metadata.get("run", {}).get("agents", "")
    try:
        order = [int(a) for a in listed.split(",")] if listed else []
    except ValueError:
        order = []
    if sorted(order) != sorted(data.agents):
        order = list(data.agents)
    return {aid: agent_hex(i) for i, aid in enumerate(order)}


def _lone(xs: list[float]) -> dict:
    """A line through one sample draws nothing: a log of one tick gave figures of empty axes
    under a legend. Such a series is drawn as a point."""
    return {"marker": "o", "ms": 5} if sum(not math.isnan(x) for x in xs) == 1 else {}


def _with_gaps(data: FlightData) -> FlightData:
    """``data`` with a NaN row inside each gap of each series, so every figure breaks its lines
    there: a log repaired past a damaged chunk was drawn with straight lines across the second
    it lost, as if the aircraft had flown them."""
    return FlightData({aid: _gapped(s) for aid, s in data.agents.items()},
                      _gapped(data.reference), _gapped(data.fleet), data.metadata,
                      data.start_ns)


def _gapped(s: Series) -> Series:
    t = s.time_s
    if len(t) < 3:
        return s
    steps = sorted(b - a for a, b in zip(t, t[1:]))
    usual = steps[len(steps) // 2]
    if not usual > 0.0:
        return s
    gaps = [i for i in range(len(t) - 1) if t[i + 1] - t[i] > GAP_FACTOR * usual]
    if not gaps:
        return s
    out = Series([], {k: [] for k in s.values})
    start = 0
    for i in gaps + [len(t) - 1]:
        out.time_s.extend(t[start:i + 1])
        for k, col in s.values.items():
            out.values[k].extend(col[start:i + 1])
        if i < len(t) - 1:  # the break: one sample's period after the last before the gap
            out.time_s.append(t[i] + usual)
            for col in out.values.values():
                col.append(math.nan)
        start = i + 1
    return out


def _ok(xs: list[float] | None) -> bool:
    return bool(xs) and any(not math.isnan(x) for x in xs)


def make_figures(data: FlightData, out_dir: Path, *, svg: bool = False) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")  # files only; never a window
    import matplotlib.pyplot as plt

    import io

    data = _with_gaps(data)
    # Every figure is drawn in memory first, so a figure that fails to draw leaves no
    # half-written set behind, and the files are written only once all of them exist.
    drawn: list[tuple[Path, bytes]] = []
    # matplotlib reads $...$ in a text as mathtext: a scenario named "gains_$k_p$" was titled
    # in math italics, and one such as "x_$^$" was a ValueError traceback.
    name = data.metadata.get("run", {}).get("scenario", "flight").replace("$", r"\$")

    def save(fig, stem: str, rect: tuple[float, ...] | None = None) -> None:
        fig.tight_layout(rect=rect)
        for ext in figure_extensions(svg):
            buf = io.BytesIO()
            fig.savefig(buf, format=ext, dpi=120)
            drawn.append((out_dir / f"{stem}.{ext}", buf.getvalue()))
        plt.close(fig)

    # 1. trajectories, top view: x = east, y = north, so north is up as on a map.
    colour = agent_colours(data)
    fig, ax = plt.subplots(figsize=(8, 7))
    for aid, s in data.agents.items():
        north, east = s.get("true_north_m"), s.get("true_east_m")
        if not (_ok(north) and _ok(east)):
            continue
        (line,) = ax.plot(east, north, lw=1.2, label=f"uav{aid}", color=colour[aid])
        marks = _marks(s.time_s)
        ax.plot([east[i] for i in marks], [north[i] for i in marks], "o", ms=4,
                color=line.get_color())
        for i in marks:
            ax.annotate(f"{s.time_s[i]:.0f} s", (east[i], north[i]), fontsize=7,
                        xytext=(3, 3), textcoords="offset points", color=line.get_color())
    r = data.reference
    if _ok(r.get("north_m")):
        ax.plot(r.get("east_m"), r.get("north_m"), "k--", lw=1.0, label="reference")
        marks = _marks(r.time_s)
        ax.plot([r.get("east_m")[i] for i in marks], [r.get("north_m")[i] for i in marks],
                "kx", ms=5)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    _legend(ax, len(data.agents))
    ax.set_title(f"{name}: trajectories (top view, marks every {MARK_EVERY_S:.0f} s)")
    save(fig, "trajectories")

    # 2. formation error
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for aid, s in data.agents.items():
        err = s.get("true_formation_error_m")
        if _ok(err):
            ax.plot(s.time_s, err, lw=1.0, label=f"uav{aid}", color=colour[aid], **_lone(err))
    eps_d = data.eps("eps_d_m")
    if eps_d is not None:
        ax.axhline(eps_d, color="k", ls=":", lw=1.0, label=f"eps_d = {eps_d:g} m")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance to formation point [m]")
    ax.set_title(f"{name}: formation error (true position)")
    ax.grid(True, alpha=0.3)
    _legend(ax, len(data.agents))
    save(fig, "formation_error")

    # 3. pairwise separation (rows of different agents share log times: same ticks)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ids = list(data.agents)
    pairs = []
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            t, d = _pair_distance(data.agents[a], data.agents[b])
            if d:
                pairs.append((a, b, t, d))
    # A fleet of n has n(n-1)/2 pairs: from six aircraft on, a line and a legend entry each
    # hid the end of the flight under the legend and repeated colours (which pair came close
    # could not be read), and from about ten the legend ran off the figure. Then only the
    # pairs that came closest are named, the others drawn in grey.
    named = {(a, b) for a, b, _, _ in pairs}
    if len(pairs) > MAX_NAMED_PAIRS:
        named = {(a, b) for a, b, _, d in sorted(pairs, key=lambda p: min(p[3]))[
            :MAX_NAMED_PAIRS]}
        for a, b, t, d in pairs:
            if (a, b) not in named:
                ax.plot(t, d, lw=0.6, color="0.78", **_lone(d))
        ax.plot([], [], lw=0.6, color="0.78", label=f"the other {len(pairs) - len(named)} pairs")
    for a, b, t, d in pairs:  # in pair order, so a pair keeps its colour
        if (a, b) in named:
            ax.plot(t, d, lw=1.0, label=f"uav{a}-uav{b}", **_lone(d))
    if not pairs:
        # Said on the figure, over the flight's own time span: a one-aircraft fleet gave
        # bare axes from 0 to 1 s, as if the log were empty or cut after a second.
        ax.text(0.5, 0.5, "one aircraft: no pair to separate" if len(ids) < 2
                else "no positions in this log", transform=ax.transAxes,
                ha="center", va="center", color="0.5")
        end_s = max((s.time_s[-1] for s in data.agents.values() if s.time_s), default=0.0)
        if end_s > 0.0:
            ax.set_xlim(0.0, end_s)
    eps_p = data.eps("eps_p_m")
    if eps_p is not None:
        ax.axhline(eps_p, color="r", ls="--", lw=1.2, label=f"eps_p = {eps_p:g} m")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance between aircraft [m]")
    ax.set_title(f"{name}: pairwise separation" + (
        f" ({len(pairs)} pairs, the {len(named)} closest in colour)"
        if len(named) < len(pairs) else ""))
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    if len(named) > 6:  # beside the axes, not over the lines
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    else:
        ax.legend(loc="best")
    save(fig, "separation")

    # 4. decision: observation, action, selector (+ global state)
    keys = [("observation", "observation (index)"), ("action", "action (index, -1 = none)"),
            ("selector", "selector (-1 Dec-POMDP, 1 PID)")]
    # Discrete signals keep their whole range on the axis: a series that never changes would
    # otherwise be autoscaled to a meaningless +-0.04 band around its value.
    fixed_range = {"observation": (-0.5, 7.5), "selector": (-1.3, 1.3)}
    has_global = _ok(data.fleet.get("global_state"))
    n_rows = len(keys) + (1 if has_global else 0)
    # A legend of every aircraft in each row ran over the row below from about ten aircraft
    # and hid the end of the flight: for a larger fleet one legend, in a margin of its own
    # beside the rows, names them for all rows (an aircraft has its colour in every row).
    beside = len(data.agents) > MAX_LEGEND_INSIDE
    legend_cols = 1 + (len(data.agents) - 1) // 50 if beside else 0
    width_in = 9 + 1.2 * legend_cols
    fig, axes = plt.subplots(n_rows, 1, figsize=(width_in, 2.2 * n_rows), sharex=True)
    for ax, (k, label) in zip(axes, keys):
        for aid, s in data.agents.items():
            v = s.get(k)
            if _ok(v):
                ax.step(s.time_s, v, where="post", lw=1.0, label=f"uav{aid}",
                        color=colour[aid], **_lone(v))
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.3)
        if k in fixed_range:
            ax.set_ylim(*fixed_range[k])
        elif ax.lines:
            lo, hi = ax.get_ylim()
            if hi - lo < 2.0:
                ax.set_ylim(min(lo, -1.5), max(hi, 1.5))
        if ax.lines and not beside:
            ax.legend(loc="upper right", fontsize=7)
        elif not ax.lines:
            ax.text(0.5, 0.5, f"no '{k}' in this log", transform=ax.transAxes,
                    ha="center", va="center", color="0.5")
    if has_global:
        ax = axes[-1]
        g = data.fleet.get("global_state")
        ax.step(data.fleet.time_s, g, where="post", color="k", lw=1.0, **_lone(g))
        ax.set_ylim(-0.5, 7.5)
        ax.set_ylabel("global state s (index)", fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(f"{name}: observations, actions, selector")
    named = next((ax for ax in axes[:len(keys)] if ax.lines), None)
    if beside and named is not None:
        fig.legend(*named.get_legend_handles_labels(), loc="upper right", fontsize=8,
                   ncol=legend_cols)
    save(fig, "decision", rect=(0, 0, 9 / width_in, 1) if beside else None)

    # 5. reference
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    if _ok(r.get("speed_mps")):
        ax1.plot(r.time_s, r.get("speed_mps"), "k", lw=1.0, **_lone(r.get("speed_mps")))
    if _ok(r.get("heading_deg")):
        ax2.plot(r.time_s, r.get("heading_deg"), "k", lw=1.0, **_lone(r.get("heading_deg")))
    ax1.set_ylabel("speed [m/s]")
    ax2.set_ylabel("heading [deg]")
    ax2.set_xlabel("time [s]")
    ax1.grid(True, alpha=0.3)
    ax2.grid(True, alpha=0.3)
    ax1.set_title(f"{name}: reference (virtual leader)")
    save(fig, "reference")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out cannot be created: {exc.strerror}", source=str(out_dir),
                          field="out") from exc
    written: list[Path] = []
    for p, content in drawn:
        try:
            p.write_bytes(content)
        except OSError as exc:
            raise ConfigError(f"cannot write figure: {exc.strerror}", source=str(p),
                              field="out") from exc
        written.append(p)
    return written


def _legend(ax, n_aircraft: int) -> None:
    """Over the axes for a few aircraft; beside them, where it hides no line, for more (13
    entries covered the outer tracks of trajectories.png)."""
    if n_aircraft > MAX_LEGEND_INSIDE:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    else:
        ax.legend(loc="best")


def _marks(time_s: list[float]) -> list[int]:
    """Indices of the first sample at or after each multiple of MARK_EVERY_S."""
    out, next_t = [], 0.0
    for i, t in enumerate(time_s):
        if t >= next_t - 1e-9:
            out.append(i)
            next_t = (math.floor(t / MARK_EVERY_S + 1e-9) + 1) * MARK_EVERY_S
    return out


def _pair_distance(a: Series, b: Series) -> tuple[list[float], list[float]]:
    cols = ("true_north_m", "true_east_m", "true_down_m")
    if not all(_ok(a.get(c)) and _ok(b.get(c)) for c in cols):
        return [], []
    index_b = {round(t, 6): i for i, t in enumerate(b.time_s)}
    ts, ds = [], []
    for i, t in enumerate(a.time_s):
        j = index_b.get(round(t, 6))
        if j is None:
            continue
        ds.append(math.dist([a.get(c)[i] for c in cols], [b.get(c)[j] for c in cols]))
        ts.append(t)
    return ts, ds


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, metavar="LOG_OR_SWEEP",
                        help="MCAP log of a flight, or a sweep's --out folder (or its "
                             "sweep.json): the distributions of its runs")
    parser.add_argument("--out", type=folder_path, default=None,
                        help="output directory (default: LOG_plots next to the log; a "
                             "sweep's: plots/ in its folder)")
    parser.add_argument("--svg", action="store_true", help="also write SVG files")


def figure_extensions(svg: bool) -> tuple[str, ...]:
    """The file extensions (no dot) each figure is written as: PNG, and SVG too if ``svg``
    (--svg)."""
    return ("png", "svg") if svg else ("png",)


def check_out_dir(out: Path, *, svg: bool = False, figures: tuple[str, ...] = FIGURES) -> None:
    """Refuse, before the log is read, an output directory that cannot be made, or one in
    which a figure's name is taken by something that is not a file."""
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                what = ("--out exists and is not a directory" if p == out
                        else f"--out cannot be created: {p} is not a directory")
                raise ConfigError(what, source=str(out), field="out")
            break
    for stem in figures:
        for ext in figure_extensions(svg):
            target = out / f"{stem}.{ext}"
            if target.exists() and not target.is_file():
                raise ConfigError("a figure's name is taken by something that is not a file",
                                  source=str(target), field="out")


def require_matplotlib() -> None:
    """matplotlib is the optional ``[plot]`` extra (``pip install .`` leaves it out): say so in
    one line before anything is read or made, instead of a traceback from the first figure."""
    try:
        import matplotlib  # noqa: F401
    except ImportError as exc:
        raise ConfigError("needs matplotlib, the optional [plot] extra: "
                          "pip install 'formation[plot]' (from a clone: pip install '.[plot]')"
                          ) from exc


def execute(args: argparse.Namespace) -> int:
    path: Path = args.log
    if path.is_dir() or path.suffix.lower() == ".json":
        return _plot_sweep(args)
    out = args.out if args.out is not None else path.with_name(path.stem + "_plots")
    require_matplotlib()
    check_out_dir(out, svg=args.svg)
    data = read_flight(path)
    written = make_figures(data, out, svg=args.svg)
    print(f"{len(written)} figures in {out}")
    return EXIT_OK


def _plot_sweep(args: argparse.Namespace) -> int:
    from formation import sweepplot

    require_matplotlib()
    out = args.out if args.out is not None else sweepplot.default_out(args.log)
    check_out_dir(out, svg=args.svg, figures=sweepplot.FIGURES)
    data = sweepplot.read_sweep(args.log)
    written = sweepplot.make_figures(data, out, svg=args.svg)
    print(f"{len(written)} figures of {sum(s.runs for s in data.sets)} runs in {out}")
    return EXIT_OK
