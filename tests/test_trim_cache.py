"""The trim cache: an aircraft that starts as one did before skips the trim search and flies
the very same bytes. Real JSBSim, real airframe files, real MCAP logs read back."""

from __future__ import annotations

import math
import pathlib
import shutil

import pytest
from mcap.reader import make_reader

from formation.airframe import load_airframe
from formation.commands.run import apply_overrides, apply_sets
from formation.fdm import Aircraft, TrimCache
from formation.interfaces import Commands, GeodeticOrigin, InitialState
from formation.orchestrator import Simulation
from formation.scenario import load_scenario

REPO = pathlib.Path(__file__).resolve().parents[1]
ORIGIN = GeodeticOrigin(-15.7639, -47.8706, 1100.0)
START = InitialState(-40.0, -25.0, 100.0, 0.2, 17.0)


def _messages(path: pathlib.Path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        return [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()]


def _properties(ac: Aircraft) -> dict[str, float]:
    fdm = ac._fdm
    out = {}
    for line in fdm.query_property_catalog("").splitlines():
        name = line.split(" ")[0]
        if name:
            try:
                out[name] = fdm[name]
            except Exception:  # noqa: BLE001 - a catalog entry that is not a number
                continue
    return out


def _same(a: dict[str, float], b: dict[str, float]) -> list[str]:
    """Names of the properties that differ (NaN equals NaN); the frame counter aside."""
    return [k for k in a if k != "simulation/frame" and
            not (a[k] == b.get(k) or (math.isnan(a[k]) and math.isnan(b.get(k, 0.0))))]


def test_a_cached_trim_flies_the_same_bytes(tmp_path):
    """sine_pid 6 s, three aircraft: without a cache, with one (searching, then cached) and
    without again; every message of every log is the same, and the third run searched
    nothing."""
    loaded = apply_overrides(load_scenario(REPO / "scenarios" / "sine_pid.yaml"), seed=None,
                             duration_s=6.0)
    cache = TrimCache()
    logs, summaries = {}, {}
    for label, c in (("none", None), ("search", cache), ("cached", cache)):
        logs[label] = tmp_path / f"{label}.mcap"
        sim = Simulation(loaded, log_path=logs[label], log_writer="inline", trim_cache=c)
        summary = sim.run().summary
        summaries[label] = {k: v for k, v in summary.items()
                            if k not in ("wall_time_s", "realtime_factor")}
        if label == "search":
            assert (cache.hits, cache.misses, len(cache)) == (0, 3, 3)
    assert (cache.hits, cache.misses) == (3, 3)
    reference = _messages(logs["none"])
    assert len(reference) > 1000
    for label in ("search", "cached"):
        assert _messages(logs[label]) == reference, label
        assert summaries[label] == summaries["none"], label


def test_a_cached_start_is_the_fresh_start_in_every_property():
    """After initialise, an aircraft whose trim came from the cache and one that searched
    hold the same value in every JSBSim property (the frame counter aside), and fly on alike."""
    af = load_airframe("ranger_ex")
    cache = TrimCache()
    searched = Aircraft(af, agent_id=1, origin=ORIGIN, integration_rate_hz=500, seed=3)
    searched.initialise(START, trim_cache=cache)
    cached = Aircraft(af, agent_id=1, origin=ORIGIN, integration_rate_hz=500, seed=3)
    cached.initialise(START, trim_cache=cache)
    assert (cache.hits, cache.misses) == (1, 1)
    assert cached.trim_result == searched.trim_result
    assert _same(_properties(searched), _properties(cached)) == []
    for ac in (searched, cached):
        ac.set_commands(Commands(19.0, 0.2, 110.0))
        ac.step(2000)
    assert searched.state() == cached.state()


def test_a_second_start_is_a_fresh_aircraft_exactly():
    """A used aircraft started again equals a fresh one in every property: its instance is
    reloaded, not reset (a reset kept the initial condition's round-off, a few ulps off)."""
    af = load_airframe("ranger_ex")
    used = Aircraft(af, agent_id=0, origin=ORIGIN, integration_rate_hz=200, seed=4,
                    turbulence_severity=3)
    used.initialise(START)
    used.set_commands(Commands(19.0, 0.3, 130.0))
    used.step(1000)
    used.initialise(START)
    fresh = Aircraft(af, agent_id=0, origin=ORIGIN, integration_rate_hz=200, seed=4,
                     turbulence_severity=3)
    fresh.initialise(START)
    assert _same(_properties(fresh), _properties(used)) == []
    used.step(600)
    fresh.step(600)
    assert used.state() == fresh.state()


def test_a_start_unlike_the_cached_ones_searches_again():
    """Each of what a trim depends on makes its own entry: the initial state, the integration
    step, the origin, an inner-loop gain; the seed does not for an airframe that draws no
    random numbers."""
    af = load_airframe("ranger_ex")
    cache = TrimCache()

    def start(airframe=af, rate=500, origin=ORIGIN, initial=START, seed=3):
        ac = Aircraft(airframe, agent_id=1, origin=origin, integration_rate_hz=rate, seed=seed)
        ac.initialise(initial, trim_cache=cache)
        return ac.trim_result

    base = start()
    assert start(seed=99) == base and cache.hits == 1
    higher = start(initial=InitialState(-40.0, -25.0, 140.0, 0.2, 17.0))
    faster = start(initial=InitialState(-40.0, -25.0, 100.0, 0.2, 19.0))
    start(rate=400)
    start(origin=GeodeticOrigin(-15.7639, -47.8706, 300.0))
    gain = next(iter(af.gains.inner_loop))
    tuned = load_airframe("ranger_ex", gain_overrides={
        f"inner_loop.{gain}": af.gains.inner_loop[gain] * 1.5})
    start(airframe=tuned)
    assert (cache.hits, cache.misses, len(cache)) == (1, 6, 6)
    assert higher.altitude_m == pytest.approx(140.0) and higher.throttle != base.throttle
    assert faster.alpha_rad < base.alpha_rad


def test_an_airframe_that_draws_random_numbers_is_cached_per_seed(tmp_path):
    """A sensor with <noise> draws from JSBSim's random stream, which the aircraft's seed
    sets: its trims are kept per seed."""
    root = tmp_path / "aircraft"
    shutil.copytree(REPO / "aircraft" / "ranger_ex", root / "ranger_ex")
    shutil.copytree(REPO / "aircraft" / "systems", root / "systems")
    model = root / "ranger_ex" / "ranger_ex.xml"
    text = model.read_text()
    noisy = ('<system name="noisy_airspeed"><channel name="noise"><sensor name="noisy-vt">'
             '<input>velocities/vt-fps</input><noise variation="ABSOLUTE">0.5</noise>'
             '</sensor></channel></system>\n</fdm_config>')
    assert text.rstrip().endswith("</fdm_config>")
    model.write_text(text.rstrip()[:-len("</fdm_config>")] + noisy)
    noisy_airframe = load_airframe("ranger_ex", root=root)
    for airframe, misses in ((noisy_airframe, 2), (load_airframe("ranger_ex"), 1)):
        cache = TrimCache()
        for seed in (1, 2, 1):
            ac = Aircraft(airframe, agent_id=1, origin=ORIGIN, integration_rate_hz=500,
                          seed=seed)
            ac.initialise(START, trim_cache=cache)
        assert (cache.misses, cache.hits) == (misses, 3 - misses), airframe.root
        if airframe is noisy_airframe:  # the element is real: JSBSim draws its noise
            ac.step(10)
            vt = ac.property_node("velocities/vt-fps").get_double_value()
            assert ac.property_node("fcs/noisy-vt").get_double_value() != vt


def test_a_sweep_worker_takes_its_later_runs_trims_from_its_cache():
    """run_one, as a sweep's worker calls it: the second seed's three aircraft start from the
    process's cache, and its summary is the one a run built without any cache gives."""
    from formation.fdm import process_trim_cache
    from formation.sweep import build_grid, make_jobs, parse_override, run_one

    loaded = load_scenario(REPO / "scenarios" / "sine_pid.yaml")
    grid = build_grid(loaded, [parse_override("duration_s=2"),
                               parse_override("sensors.gps.sigma_m=1.5")])
    jobs = make_jobs(loaded, grid, [1, 2], None)
    cache = process_trim_cache()
    run_one(jobs[0])
    hits = cache.hits
    second = run_one(jobs[1])
    assert cache.hits == hits + 3
    fresh = Simulation(apply_overrides(apply_sets(
        load_scenario(REPO / "scenarios" / "sine_pid.yaml"),
        ["duration_s=2", "sensors.gps.sigma_m=1.5"]), seed=2, duration_s=None),
        log_path=None).run().summary
    drop = ("wall_time_s", "realtime_factor")
    assert {k: v for k, v in second.items() if k not in drop} == \
        {k: v for k, v in fresh.items() if k not in drop}


def test_an_edited_engine_file_in_engines_makes_a_new_entry(tmp_path):
    """JSBSim loads an engine from the airframe's Engines/ folder (the loader accepts it
    there): editing it between two starts in one process must trim again, as a fresh start
    does, and change the log's airframe hash."""
    from formation.provenance import airframe_files, files_sha256

    root = tmp_path / "aircraft"
    shutil.copytree(REPO / "aircraft" / "ranger_ex", root / "ranger_ex")
    shutil.copytree(REPO / "aircraft" / "systems", root / "systems")
    (root / "ranger_ex" / "Engines").mkdir()
    motor = root / "ranger_ex" / "Engines" / "motor_ranger_ex.xml"
    (root / "ranger_ex" / "motor_ranger_ex.xml").rename(motor)
    cache = TrimCache()

    def start(trim_cache):
        airframe = load_airframe("ranger_ex", root=root)
        ac = Aircraft(airframe, agent_id=1, origin=ORIGIN, integration_rate_hz=200, seed=1)
        ac.initialise(START, trim_cache=trim_cache)
        return ac.trim_result, files_sha256(airframe_files(airframe), airframe.root)

    before, hash_before = start(cache)
    text = motor.read_text()
    assert "300.0" in text
    motor.write_text(text.replace("300.0", "250.0"))   # a weaker motor: more throttle
    cached, hash_after = start(cache)
    fresh, _ = start(None)
    assert hash_after != hash_before
    assert fresh.throttle > before.throttle + 0.01
    assert cached == fresh and (cache.hits, cache.misses) == (0, 2)


def test_a_start_that_cannot_be_trimmed_is_not_searched_again():
    """A sweep's every seed of a set whose aircraft cannot start (below the stall speed)
    searched the trim again, to fail again the same way: the cache now keeps the failure,
    and a second aircraft starting alike fails at once with the same words."""
    from formation.errors import TrimError

    af = load_airframe("ranger_ex")
    cache = TrimCache()
    too_slow = InitialState(-40.0, -25.0, 100.0, 0.2, 9.0)
    errors = []
    for _ in range(2):
        ac = Aircraft(af, agent_id=1, origin=ORIGIN, integration_rate_hz=500, seed=3)
        with pytest.raises(TrimError) as caught:
            ac.initialise(too_slow, trim_cache=cache)
        errors.append(str(caught.value))
    assert "cannot trim level flight at 9.00 m/s" in errors[0], errors[0]
    assert errors[1] == errors[0]
    assert (cache.hits, cache.misses) == (1, 1)
    # and without a cache, the same failure, searched
    ac = Aircraft(af, agent_id=1, origin=ORIGIN, integration_rate_hz=500, seed=3)
    with pytest.raises(TrimError) as caught:
        ac.initialise(too_slow)
    assert str(caught.value) == errors[0]
