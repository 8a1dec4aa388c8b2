"""formation plot: figures from a real log, without the simulator."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from formation import plot
from formation.errors import ConfigError

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_log import fly  # noqa: E402

FIGURES = ("trajectories", "formation_error", "separation", "decision", "reference")


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("plot") / "flight.mcap"
    fly(path, duration_s=25.0)
    return path


def test_every_figure_is_written_and_not_blank(log_path, tmp_path):
    import matplotlib.image as mpimg
    import numpy as np

    out = tmp_path / "figs"
    assert plot.execute(argparse.Namespace(log=log_path, out=out, svg=True)) == 0
    for stem in FIGURES:
        png = out / f"{stem}.png"
        img = mpimg.imread(png)
        assert img.shape[0] >= 400 and img.shape[1] >= 600, (stem, img.shape)
        assert float(np.std(img[..., :3])) > 0.02, f"{stem}.png looks blank"
        assert "<svg" in (out / f"{stem}.svg").read_text()


def test_reads_values_and_eps_from_the_log(log_path):
    data = plot.read_flight(log_path)
    assert sorted(data.agents) == [1, 2, 3]
    assert data.eps("eps_p_m") == 10.0 and data.eps("eps_d_m") == 3.0
    s = data.agents[2]
    assert s.time_s[0] == 0.0 and s.time_s[-1] == pytest.approx(25.0)
    assert len(s.get("observation")) == len(s.time_s)
    assert plot._marks(s.time_s) == [0, 500, 1000]  # 0, 10, 20 s at 50 Hz


def test_plot_never_imports_the_simulator(log_path, tmp_path):
    code = ("import sys, argparse, pathlib; from formation import plot; "
            f"plot.execute(argparse.Namespace(log=pathlib.Path({str(log_path)!r}), "
            f"out=pathlib.Path({str(tmp_path / 'o')!r}), svg=False)); "
            "bad = [m for m in sys.modules if m == 'jsbsim' or m.startswith(("
            "'formation.orchestrator', 'formation.fdm', 'formation.log', 'foxglove'))]; "
            "assert not bad, bad")
    repo = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-c", code], cwd=repo, capture_output=True,
                          text=True, timeout=300,
                          env={"PYTHONPATH": str(repo), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_bad_input_is_a_config_error(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_text("hello")
    with pytest.raises(ConfigError, match="not an MCAP"):
        plot.read_flight(bad)
    with pytest.raises(ConfigError, match="no such file"):
        plot.read_flight(tmp_path / "missing.mcap")


def test_truncated_log_is_plotted_or_refused_clearly(log_path, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log_path.read_bytes()[: log_path.stat().st_size // 2])
    try:
        data = plot.read_flight(cut)
    except ConfigError as exc:
        assert "repair" in str(exc)
    else:
        assert data.agents


def _plot_cli(argv: list[str], capsys) -> tuple[int, list[str]]:
    from formation.cli import main

    code = main(["plot", *argv])
    return code, capsys.readouterr().err.strip().splitlines()


def test_a_log_cut_anywhere_is_plotted_or_refused_in_one_line(log_path, tmp_path, capsys):
    """A killed run can leave any prefix: a 20-byte one made the reader seek before the start
    (OSError), one cut in a record field gave struct.error; neither was a clear error."""
    data = log_path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:20])
    out = tmp_path / "figs"
    code, err = _plot_cli([str(cut), "--out", str(out)], capsys)
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"formation plot: {cut}: cannot read log") and "repair" in err[0]
    assert not out.exists()
    for n in [*range(300), *range(300, len(data), 7919)]:
        cut.write_bytes(data[:n])
        try:
            assert plot.read_flight(cut).agents, n
        except ConfigError as exc:
            assert "\n" not in str(exc) and str(exc).startswith(f"{cut}: "), n


def test_a_damaged_log_is_refused_in_one_line_not_plotted_wrong(log_path, tmp_path):
    """Bytes damaged inside a chunk (a bad copy, a flaky card) gave a ZstdError traceback, or
    decompressed to other numbers and figures of a flight that never happened: the chunks'
    CRCs were not checked."""
    from mcap.reader import make_reader

    def numbers(d: plot.FlightData) -> str:
        return repr([(a, s.time_s, sorted(s.values.items())) for a, s in d.agents.items()])

    data = log_path.read_bytes()
    with open(log_path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 3
    original = numbers(plot.read_flight(log_path))
    bad = tmp_path / "bad.mcap"
    outcomes = set()
    for c in chunks:
        for frac, bit in ((0.3, 0), (0.5, 3), (0.8, 7), (0.5, None)):
            b = bytearray(data)
            pos = c.chunk_start_offset + int(c.chunk_length * frac)
            if bit is None:
                b[pos:pos + 64] = bytes(64)
            else:
                b[pos] ^= 1 << bit
            bad.write_bytes(bytes(b))
            try:
                got = plot.read_flight(bad)
            except ConfigError as exc:
                assert "\n" not in str(exc) and str(exc).startswith(f"{bad}: cannot read log")
                assert "repair" in str(exc)
                outcomes.add("refused")
            else:
                assert numbers(got) == original, (c.chunk_start_offset, frac, bit)
    assert outcomes == {"refused"}


def test_a_scenario_name_with_dollar_signs_is_printed_as_written(log_path, tmp_path):
    # matplotlib takes $...$ as mathtext: "x_$^$" was a ValueError traceback, "gains_$k_p$"
    # a title in math italics.
    import matplotlib

    data = plot.read_flight(log_path)
    for name in ("x_$^$", "gains_$k_p$"):
        data.metadata["run"]["scenario"] = name
        out = tmp_path / name
        with matplotlib.rc_context({"svg.fonttype": "none"}):
            plot.make_figures(data, out, svg=True)
        svg = (out / "trajectories.svg").read_text()
        assert f"{name}: trajectories" in svg, name


@pytest.mark.parametrize("under", ["", "sub"])
def test_out_that_is_a_file_is_one_line_exit_2_before_reading(log_path, tmp_path, capsys,
                                                              under):
    afile = tmp_path / "afile"
    afile.write_text("keep")
    out = afile / under if under else afile
    code, err = _plot_cli([str(log_path), "--out", str(out)], capsys)
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"formation plot: {out}: out: --out "), err
    assert afile.read_text() == "keep" and sorted(tmp_path.iterdir()) == [afile]
    # checked before the log is read: a bad log behind a bad --out still names --out
    code, err = _plot_cli([str(tmp_path / "missing.mcap"), "--out", str(out)], capsys)
    assert code == 2 and "--out" in err[0], err


@pytest.mark.parametrize("taken", ["decision.png", "reference.svg"])
def test_a_figure_name_taken_by_a_directory_is_one_line_and_writes_nothing(
        log_path, tmp_path, capsys, taken):
    """A directory where a figure goes (e.g. decision.png/) was a matplotlib traceback
    (IsADirectoryError) after the first figures had already been written."""
    out = tmp_path / "figs"
    (out / taken).mkdir(parents=True)
    code, err = _plot_cli([str(log_path), "--out", str(out), "--svg"], capsys)
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"formation plot: {out / taken}: out: "), err
    assert sorted(p.name for p in out.iterdir()) == [taken]


def test_without_svg_an_svg_name_taken_by_a_directory_does_not_matter(log_path, tmp_path,
                                                                    capsys):
    out = tmp_path / "figs"
    (out / "decision.svg").mkdir(parents=True)
    code, err = _plot_cli([str(log_path), "--out", str(out)], capsys)
    assert code == 0, err
    assert {p.name for p in out.iterdir()} == {"decision.svg", *(f"{s}.png" for s in plot.FIGURES)}


def test_a_directory_given_as_the_log_is_named_so(tmp_path, capsys):
    code, err = _plot_cli([str(tmp_path), "--out", str(tmp_path / "figs")], capsys)
    assert code == 2 and err == [f"formation plot: {tmp_path}: is a directory without "
                                 "sweep.json: not a flight's log, nor the --out of a sweep "
                                 "that has ended (its table is written at the end)"], err


def test_without_matplotlib_it_is_one_line_exit_2_and_nothing_made(log_path, tmp_path):
    """``pip install .`` leaves out matplotlib (the [plot] extra), and `formation plot` was a
    ModuleNotFoundError traceback (exit 1). The import is blocked the way Python reports an
    absent package (``sys.modules[name] = None`` makes ``import`` raise ImportError); the
    real command line, log and output folder are used."""
    out = tmp_path / "figs"
    code = ("import sys; sys.modules['matplotlib'] = None; from formation.cli import main; "
            f"sys.exit(main(['plot', {str(log_path)!r}, '--out', {str(out)!r}]))")
    repo = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300,
                          env={"PYTHONPATH": str(repo), "PATH": "/usr/bin:/bin"})
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1, proc.stderr[-2000:]
    assert err[0].startswith("formation plot: needs matplotlib") and "formation[plot]" in err[0]
    assert not out.exists()
