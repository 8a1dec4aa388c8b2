"""The summary's figures recomputed from the MCAP log alone, by the README's definitions.

The flight logs at the outer-loop rate (100 Hz), so the log holds every tick the metrics saw
(true positions and main points at the tick's start) and the recomputation must agree to
rounding, not just to the 50 Hz log's sampling. The log is read with the ``mcap`` reader and
the test suite's own protobuf decoder (tests/mcap_check.py), not the project's log code.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from conftest import SCENARIOS, run_cli
from mcap_check import check_with_python_reader


def _variant(tmp_path: Path, name: str, replace: tuple) -> Path:
    text = (SCENARIOS / "sine_pid.yaml").read_text()
    for old, new in replace:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / f"{name}.yaml"
    path.write_text(text)
    return path


def _fly(scenario: Path) -> tuple[dict, Path]:
    summary = scenario.with_suffix(".json")
    log = scenario.with_suffix(".mcap")
    proc = run_cli(["run", str(scenario), "--no-progress", "--summary", str(summary),
                    "--out", str(log)])
    assert proc.returncode == 0, proc.stderr
    return json.loads(summary.read_text()), log


def _series(log: Path) -> tuple[dict[int, list[tuple[float, tuple, float]]], float]:
    """Per agent: (time_s, true position NED, distance to the main point), and eps_d_m."""
    read = check_with_python_reader(log)
    start_ns = int(read.metadata["run"]["start_time_ns"])
    eps_d_m = float(read.metadata["formation"]["eps_d_m"])
    out = {}
    for topic, msgs in read.messages.items():
        m = re.fullmatch(r"/uav(\d+)/state", topic)
        if not m:
            continue
        rows = []
        for ns, d in msgs:
            def g(k):  # protobuf leaves zero-valued fields out
                return d.get(k, 0.0)
            pos = (g("true_north_m"), g("true_east_m"), g("true_down_m"))
            tgt = (g("target_north_m"), g("target_east_m"), g("target_down_m"))
            rows.append(((ns - start_ns) / 1e9, pos, math.dist(pos, tgt)))
        out[int(m.group(1))] = rows
    return out, eps_d_m


@pytest.fixture(scope="module")
def removed_late(tmp_path_factory) -> tuple[dict, dict, float]:
    """sine_pid for 20 s, logged at 100 Hz; agent 3 removed at 17 s, inside the run's last
    quarter (from 15 s), the others fly on."""
    tmp = tmp_path_factory.mktemp("metrics_from_log")
    path = _variant(tmp, "removed17", (
        ("duration_s: 100", "duration_s: 20"),
        ("log_hz: 50", "log_hz: 100")))
    path.write_text(path.read_text() + (
        "faults:\n  - {type: agent_removed, agent: 3, start_s: 17.0}\n"
        "termination: {continue_on_aircraft_loss: true}\n"))
    summary, log = _fly(path)
    series, eps_d_m = _series(log)
    return summary, series, eps_d_m


def test_per_agent_figures_are_over_the_last_quarter_of_the_run(removed_late) -> None:
    """Every agent's steady-state and last-quarter figures are over the run's last 25 %, the
    lost one's too: agent 3 (gone at 17 s of 20 s) used to be averaged over the last quarter
    of its own flight (from 12.7 s), a window the README's definition does not have."""
    summary, series, _ = removed_late
    assert summary["per_agent"]["3"]["lost"] == {"time_s": 17.0, "cause": "removed by scenario"}
    run_last_s = max(t for rows in series.values() for t, _, _ in rows)
    cutoff_s = 0.75 * run_last_s
    steady = []
    for aid, rows in series.items():
        pa = summary["per_agent"][str(aid)]
        tail = [e for t, _, e in rows if t >= cutoff_s]
        errors = [e for _, _, e in rows]
        assert pa["steady_state_error_m"] == pytest.approx(sum(tail) / len(tail), rel=1e-9)
        assert pa["max_error_last_quarter_m"] == pytest.approx(max(tail), rel=1e-9)
        assert pa["final_error_m"] == pytest.approx(errors[-1], rel=1e-9)
        assert pa["rms_error_m"] == pytest.approx(
            math.sqrt(sum(e * e for e in errors) / len(errors)), rel=1e-9)
        if pa["lost"] is None:
            steady.append(sum(tail) / len(tail))
    assert len(steady) == 2
    assert summary["steady_state_error_m"] == pytest.approx(max(steady), rel=1e-9)


def test_separation_and_join_from_the_log(removed_late) -> None:
    summary, series, eps_d_m = removed_late
    at = {aid: {t: (p, e) for t, p, e in rows} for aid, rows in series.items()}
    times = sorted({t for rows in series.values() for t, _, _ in rows})
    best = (math.inf, None, None)
    join_s = None
    for t in times:
        present = sorted(a for a in at if t in at[a])
        for i, a in enumerate(present):
            for b in present[i + 1:]:
                d = math.dist(at[a][t][0], at[b][t][0])
                if d < best[0]:
                    best = (d, t, [a, b])
        if join_s is None and len(present) == len(at) and all(
                at[a][t][1] <= eps_d_m for a in present):
            join_s = t
    assert summary["min_separation_m"] == pytest.approx(best[0], rel=1e-9)
    # the tick's time as the log stamps it, like the events' times: not k * dt's float noise
    assert summary["min_separation_time_s"] == best[1]
    assert summary["min_separation_pair"] == best[2]
    assert join_s is not None
    assert summary["join_time_s"] == join_s


def test_an_agent_lost_before_the_last_quarter_has_no_steady_state(tmp_path: Path) -> None:
    """Agent 3 removed at 12 s of 20 s never flies the run's last quarter (from 15 s): no
    steady-state figure, rather than one over 9-12 s (its own flight's last quarter)."""
    path = _variant(tmp_path, "removed12", (("duration_s: 100", "duration_s: 20"),))
    path.write_text(path.read_text() + (
        "faults:\n  - {type: agent_removed, agent: 3, start_s: 12.0}\n"
        "termination: {continue_on_aircraft_loss: true}\n"))
    summary, _ = _fly(path)
    a3 = summary["per_agent"]["3"]
    assert a3["lost"] == {"time_s": 12.0, "cause": "removed by scenario"}
    assert a3["steady_state_error_m"] is None and a3["max_error_last_quarter_m"] is None
    assert a3["final_error_m"] is not None and a3["rms_error_m"] is not None
    assert summary["steady_state_error_m"] == max(summary["per_agent"][a]["steady_state_error_m"]
                                                  for a in ("1", "2"))


def test_an_open_ended_fault_runs_to_the_last_tick(removed_late) -> None:
    """agent_removed has no end: its 'during' is from its start to the end of the flight, the
    run's last tick included (it used to stop one tick short: [start, last tick))."""
    summary, series, _ = removed_late
    (fault,) = summary["faults"]
    assert fault["type"] == "agent_removed" and fault["end_s"] is None
    start_s = fault["start_s"]
    for aid, rows in series.items():
        fa = fault["agents"][str(aid)]
        before = [e for t, _, e in rows if start_s - 10.0 <= t < start_s]
        during = [e for t, _, e in rows if t >= start_s]
        assert fa["mean_error_before_m"] == pytest.approx(sum(before) / len(before), rel=1e-9)
        if not during:  # the removed agent flies no tick from its removal on
            assert fa["mean_error_during_m"] is None and fa["max_error_during_m"] is None
            continue
        assert fa["mean_error_during_m"] == pytest.approx(sum(during) / len(during), rel=1e-12)
        assert fa["max_error_during_m"] == pytest.approx(max(during), rel=1e-12)
        assert fa["mean_error_after_m"] is None and fa["recovery_time_s"] is None


def test_a_fault_window_takes_the_ticks_its_events_act_at(tmp_path: Path) -> None:
    """At 60 Hz the tick of 7.4 s is 444 * (1 / 60) = 7.3999999 s: the fault schedule ends the
    fault there (1e-9 s early counting), and the log stamps that tick 7.4 s. Its figures used
    to count that tick as during the fault and measure the recovery from the next one
    (0.016667 s where the error was already back)."""
    path = _variant(tmp_path, "gps60", (
        ("duration_s: 100", "duration_s: 12"),
        ("rates: {integration_hz: 500, outer_loop_hz: 100, radio_hz: 10, log_hz: 50, "
         "scene_hz: 10}",
         "rates: {integration_hz: 480, outer_loop_hz: 60, radio_hz: 10, log_hz: 60, "
         "scene_hz: 10}")))
    path.write_text(path.read_text() + (
        "faults:\n  - {type: gps_degraded, agent: 1, start_s: 3.7, end_s: 7.4, sigma_m: 20.0}\n"))
    summary, log = _fly(path)
    series, _ = _series(log)
    assert [e["time_s"] for e in summary["events"] if e["name"].startswith("fault_")] == [3.7, 7.4]
    (fault,) = summary["faults"]
    start_s, end_s = fault["start_s"], fault["end_s"]
    for aid, rows in series.items():
        fa = fault["agents"][str(aid)]
        before = [e for t, _, e in rows if start_s - 10.0 <= t < start_s]
        during = [e for t, _, e in rows if start_s <= t < end_s]
        after = [e for t, _, e in rows if end_s <= t < end_s + 10.0]
        threshold = sum(before) / len(before) + 1.0
        recovery = next(round(t - end_s, 6) for t, _, e in rows if t >= end_s and e <= threshold)
        assert len(during) == round((end_s - start_s) * 60)
        assert fa["mean_error_before_m"] == pytest.approx(sum(before) / len(before), rel=1e-12)
        assert fa["mean_error_during_m"] == pytest.approx(sum(during) / len(during), rel=1e-12)
        assert fa["max_error_during_m"] == pytest.approx(max(during), rel=1e-12)
        assert fa["mean_error_after_m"] == pytest.approx(sum(after) / len(after), rel=1e-12)
        assert fa["recovery_time_s"] == recovery


def test_an_agent_removed_at_the_start_has_every_figure_null(tmp_path: Path) -> None:
    """Agent 3 removed at 0 s flies no tick: its per-agent record has the keys every agent's
    has, null (its takeovers none), where it used to hold steady_state_error_m alone and a
    script reading its rms_error_m failed with a KeyError."""
    path = _variant(tmp_path, "removed0", (("duration_s: 100", "duration_s: 2"),))
    path.write_text(path.read_text() + (
        "faults:\n  - {type: agent_removed, agent: 3, start_s: 0.0}\n"
        "termination: {continue_on_aircraft_loss: true}\n"))
    summary, _ = _fly(path)
    a1, a3 = summary["per_agent"]["1"], summary["per_agent"]["3"]
    assert a3["lost"] == {"time_s": 0.0, "cause": "removed by scenario"}
    assert set(a3) == set(a1)
    assert a3["decpomdp_takeover_times_s"] == []
    assert all(a3[k] is None for k in a1
               if k not in ("lost", "radio_packets_received", "decpomdp_takeover_times_s"))
