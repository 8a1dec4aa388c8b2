"""Bad input found in review: each case through the real CLI, in a fresh interpreter.

The standard: exit 2, one line on stderr naming the file, the line and the field, no
traceback, and nothing written (an existing log is left untouched).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from conftest import SCENARIOS, run_cli

BASE = (SCENARIOS / "sine_pid.yaml").read_text()


def _mutate(old: str, new: str) -> str:
    assert old in BASE, old
    return BASE.replace(old, new, 1)


def _assert_bad_input(proc, *needles: str) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err
    return err


def _validates(tmp_path: Path, text: str) -> None:
    good = tmp_path / "good.yaml"
    good.write_text(text)
    proc = run_cli(["validate", str(good)], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr


def _bad_run_writes_nothing(tmp_path: Path, text: str, *needles: str,
                            extra: tuple[str, ...] = ()) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    logs = tmp_path / "logs"
    logs.mkdir()
    keep = logs / "keep.mcap"
    keep.write_bytes(b"precious")
    _assert_bad_input(run_cli(["validate", str(bad)], cwd=tmp_path), *needles)
    _assert_bad_input(run_cli(["run", str(bad), "--out", str(keep), "--no-progress", *extra],
                              cwd=tmp_path), *needles)
    assert sorted(p.name for p in logs.iterdir()) == ["keep.mcap"]
    assert keep.read_bytes() == b"precious"


# Each of these passed validation; `run` then crashed mid-flight with a traceback (NaN to int,
# inf to int, a summary JSON refusing inf), leaving a partial log or a log without a summary.
NON_FINITE = {
    "nan_speed": (_mutate("speed_mps: 17.0", "speed_mps: .nan"), ":19:", "reference.speed_mps"),
    "nan_string_speed": (_mutate("speed_mps: 17.0", "speed_mps: nan"), ":19:",
                         "reference.speed_mps"),
    "inf_altitude": (_mutate("altitude_m: 100.0\nformation", "altitude_m: .inf\nformation"),
                     ":21:", "reference.altitude_m"),
    "nan_wind": (_mutate("radio: {", "environment: {wind_ned_mps: [.nan, 0, 0]}\nradio: {"),
                 ":44:", "environment.wind_ned_mps[0]"),
    "inf_offset": (_mutate("main_m: [15.0, 0.0, 0.0]", "main_m: [.inf, 0.0, 0.0]"), ":27:",
                   "formation.offsets[1].main_m[0]"),
    "huge_offset": (_mutate("main_m: [15.0, 0.0, 0.0]", "main_m: [1.0e+300, 0.0, 0.0]"), ":27:",
                    "formation.offsets[1].main_m[0]"),
    "inf_gps_sigma": (_mutate("sigma_m: 0.0", "sigma_m: .inf"), ":43:", "sensors.gps.sigma_m"),
    "huge_gps_sigma": (_mutate("sigma_m: 0.0", "sigma_m: 1.0e+6"), ":43:", "sensors.gps.sigma_m"),
    "inf_duration": (_mutate("duration_s: 100", "duration_s: .inf"), ":12:", "duration_s"),
    "huge_duration": (_mutate("duration_s: 100", "duration_s: 1.0e+308"), ":12:", "duration_s"),
    "inf_latency": (_mutate("latency_s: 0.0", "latency_s: .inf"), ":44:", "radio.latency_s"),
    "nan_gain": (_mutate("controller: {type: pid}", "controller: {type: pid, speed: {kp: .nan}}"),
                 ":33:", "agents[0].controller.speed.kp"),
}


@pytest.mark.parametrize("case", sorted(NON_FINITE))
def test_non_finite_and_huge_numbers_are_bad_input(case: str, tmp_path: Path) -> None:
    text, line, field = NON_FINITE[case]
    _bad_run_writes_nothing(tmp_path, text, f"bad.yaml{line}", field)


def test_infinity_where_it_means_unlimited_still_validates(tmp_path: Path) -> None:
    _validates(tmp_path, _mutate("radio: {loss_probability: 0.0, latency_s: 0.0}",
                                 "radio: {range_m: .inf, stale_after_s: .inf}").replace(
        "controller: {type: pid}", "controller: {type: pid, turn: {n_f: .inf}}", 1))


def test_duration_shorter_than_one_tick_is_bad_input(tmp_path: Path) -> None:
    # used to "complete" with exit 0 after 0.0 s, writing an empty log and a summary of n/a
    _bad_run_writes_nothing(tmp_path, _mutate("duration_s: 100", "duration_s: 0.001"),
                            "bad.yaml:12:", "duration_s", "outer-loop tick")


@pytest.mark.parametrize("value", ["inf", "1e308", "0.001", "nan", "0", "-3"])
def test_bad_duration_option_is_bad_input(value: str, tmp_path: Path) -> None:
    good = tmp_path / "good.yaml"
    good.write_text(BASE)
    keep = tmp_path / "keep.mcap"
    keep.write_bytes(b"precious")
    proc = run_cli(["run", str(good), f"--duration={value}", "--out", str(keep),
                    "--no-progress"], cwd=tmp_path)
    _assert_bad_input(proc, "--duration")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.yaml", "keep.mcap"]
    assert keep.read_bytes() == b"precious"


# --out / --summary: on the original code the first three flew and then overwrote an input or
# the log; the last two raised a traceback (one of them after the whole flight, log written).
OUTPUTS = {
    "out_is_the_scenario": (["--out", "s.yaml"], "is the scenario file"),
    "summary_is_the_scenario": (["--out", "a.mcap", "--summary", "s.yaml"],
                                "is the scenario file"),
    "summary_is_the_log": (["--out", "keep.mcap", "--summary", "keep.mcap"], "same file"),
    "default_summary_is_the_log": (["--out", "keep.json"], "same file"),
    "out_under_a_file": (["--out", "keep.mcap/a.mcap"], "keep.mcap is not a directory"),
    "summary_under_a_file": (["--out", "a.mcap", "--summary", "keep.mcap/s.json"],
                             "keep.mcap is not a directory"),
    # a name no file system takes: the checks' own stat() raised a traceback
    "out_name_too_long": (["--out", "x" * 300 + ".mcap"], "name too long"),
    "summary_name_too_long": (["--out", "a.mcap", "--summary", "x" * 300 + ".json"],
                              "name too long"),
}


@pytest.mark.parametrize("case", sorted(OUTPUTS))
def test_outputs_that_would_replace_an_input_or_cannot_be_written(case: str,
                                                                  tmp_path: Path) -> None:
    args, needle = OUTPUTS[case]
    (tmp_path / "s.yaml").write_text(BASE)
    for name in ("keep.mcap", "keep.json"):
        (tmp_path / name).write_bytes(b"precious")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    proc = run_cli(["run", "s.yaml", "--duration", "1", "--no-progress", *args], cwd=tmp_path)
    option = "--summary" if "--summary" in args or case == "default_summary_is_the_log" \
        else "--out"
    _assert_bad_input(proc, needle, option)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


@pytest.mark.parametrize("option", ["--out", "--summary"])
def test_outputs_that_are_not_regular_files_are_refused(option: str, tmp_path: Path) -> None:
    # each output is renamed over its path: the FIFO was replaced by the log or the summary
    (tmp_path / "s.yaml").write_text(BASE)
    os.mkfifo(tmp_path / "pipe")
    proc = run_cli(["run", "s.yaml", "--duration", "1", "--no-progress", option, "pipe"],
                   cwd=tmp_path)
    _assert_bad_input(proc, f"pipe: {option}: exists and is not a regular file")
    assert stat.S_ISFIFO((tmp_path / "pipe").lstat().st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe", "s.yaml"]


def test_summary_may_not_replace_a_policy_file(tmp_path: Path) -> None:
    import shutil

    shutil.copy(SCENARIOS / "sine_hybrid.yaml", tmp_path / "h.yaml")
    shutil.copytree(SCENARIOS / "policies", tmp_path / "policies")
    policy = tmp_path / "policies" / "hybrid_jesp_h2.json"
    before = policy.read_bytes()
    proc = run_cli(["run", "h.yaml", "--duration", "1", "--no-progress", "--summary",
                    "policies/hybrid_jesp_h2.json"], cwd=tmp_path)
    _assert_bad_input(proc, "policy file", "--summary")
    assert policy.read_bytes() == before
    assert not (tmp_path / "logs").exists()


def test_good_run_writes_log_and_summary(tmp_path: Path) -> None:
    (tmp_path / "s.yaml").write_text(BASE)
    proc = run_cli(["run", "s.yaml", "--duration", "1", "--no-progress", "--out",
                    "new/dir/a.mcap"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (tmp_path / "new" / "dir").iterdir()) == ["a.json", "a.mcap"]


def test_the_run_line_tells_a_short_runs_wall_time(tmp_path: Path) -> None:
    # "completed after 1.0 s simulated in 0.0 s (27.2x real time)": the wall time printed
    # to one decimal said nothing, and contradicted the factor beside it
    import re
    (tmp_path / "s.yaml").write_text(BASE)
    proc = run_cli(["run", "s.yaml", "--duration", "1", "--no-progress", "--no-log"],
                   cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    m = re.search(r"after ([0-9.]+) s simulated in ([0-9.]+) s \(([0-9.]+)x real time\)",
                  proc.stdout)
    assert m, proc.stdout
    sim_s, wall_s, factor = map(float, m.groups())
    assert wall_s > 0.0 and wall_s * factor == pytest.approx(sim_s, rel=0.05)


def test_validate_agrees_with_run_about_an_untrimmable_start(tmp_path: Path) -> None:
    # validate said "ok" and run refused it: no ranger_ex trims at 300 m/s
    _bad_run_writes_nothing(tmp_path, _mutate("airspeed_mps: 17.0}", "airspeed_mps: 300.0}"),
                            "bad.yaml:32:", "agents[0].initial", "cannot start here")


def _bomb(levels: int) -> str:
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]")
    return "\n".join(lines) + "\n"


YAML_SHAPES = {
    # 10^6 values here; 10 levels (10^10) ran until killed, filling the memory
    "alias_bomb": (_bomb(6), ["bad.yaml:", "aliases"]),
    "recursive_alias_sequence": ("name: &a [*a]\n", ["bad.yaml:1:", "name[0]", "contains it"]),
    "recursive_alias_mapping": ("name: &a {x: *a}\n", ["bad.yaml:1:", "name.x", "contains it"]),
    "nested_too_deeply": ("name: " + "[" * 3000 + "]" * 3000 + "\n",
                          ["bad.yaml", "nested too deeply"]),
    "nested_deep_but_parseable": ("name: " + "[" * 200 + "]" * 200 + "\n",
                                  ["bad.yaml:1:", "nested more than"]),
}


@pytest.mark.parametrize("case", sorted(YAML_SHAPES))
def test_hostile_yaml_shapes_are_one_line(case: str, tmp_path: Path) -> None:
    text, needles = YAML_SHAPES[case]
    (tmp_path / "bad.yaml").write_text(text)
    for command in (["validate", "bad.yaml"], ["run", "bad.yaml", "--no-progress"]):
        _assert_bad_input(run_cli(command, cwd=tmp_path, timeout=120), *needles)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]


def test_non_utf8_byte_names_its_line(tmp_path: Path) -> None:
    (tmp_path / "bad.yaml").write_bytes(BASE.encode().replace(b"seed: 1\n", b"seed: 1 \xff\n"))
    _assert_bad_input(run_cli(["validate", "bad.yaml"], cwd=tmp_path), "bad.yaml:13:",
                      "not UTF-8", "0xff")


@pytest.mark.parametrize("start", ["0001-01-01T00:00:00Z", "1960-01-01T00:00:00Z",
                                   "2600-01-01T00:00:00Z", "9999-12-31T23:59:59Z"])
def test_start_time_outside_the_log_clock_is_bad_input(start: str, tmp_path: Path) -> None:
    # validated, then the log writer failed on the first message: exit 1 and a stray
    # .partial file (with --log-writer inline, a traceback)
    _bad_run_writes_nothing(tmp_path, _mutate('"2026-01-01T12:00:00Z"', f'"{start}"'),
                            "bad.yaml:14:", "start_time_utc", "must lie in",
                            extra=("--log-writer", "inline"))


def test_steps_out_of_order_are_bad_input(tmp_path: Path) -> None:
    # validated, and the reference never took the 120 m step (bisection on unsorted times)
    text = _mutate("altitude_m: 100.0\nformation",
                   "altitude_m: {type: steps, initial: 100, steps: [[50, 120], [10, 80]]}\n"
                   "formation")
    _bad_run_writes_nothing(tmp_path, text, "bad.yaml:21:", "reference.altitude_m.steps",
                            "must not decrease")


PROFILE_MESSAGES = {
    # was "reference.turn_rate_rps: Input should be a valid number" (the number branch of the
    # profile union) for every mistake inside a profile mapping
    "typo_inside_a_sine": (_mutate("amplitude: 0.05", "amplitud: 0.05"),
                           "reference.turn_rate_rps.amplitud"),
    "bad_value_inside_a_sine": (_mutate("amplitude: 0.05", "amplitude: big"),
                                "reference.turn_rate_rps.amplitude: Input should be a valid "
                                "number"),
    "unknown_profile_type": (_mutate("type: sine", "type: sawtooth"), "'sawtooth'"),
}


@pytest.mark.parametrize("case", sorted(PROFILE_MESSAGES))
def test_mistake_inside_a_profile_is_named(case: str, tmp_path: Path) -> None:
    text, needle = PROFILE_MESSAGES[case]
    (tmp_path / "bad.yaml").write_text(text)
    _assert_bad_input(run_cli(["validate", "bad.yaml"], cwd=tmp_path), "bad.yaml:20:", needle)


@pytest.mark.parametrize("name", ["../escape", "sub/dir", "/abs/path", '"a\\nb"', "' lead'"])
def test_a_name_that_is_not_a_file_name_is_bad_input(name: str, tmp_path: Path) -> None:
    # the default log is logs/<name>-seed<seed>.mcap: "../escape" wrote beside logs/, an
    # absolute name anywhere on the disk
    work = tmp_path / "work"
    work.mkdir()
    (work / "s.yaml").write_text(_mutate("name: sine_pid", f"name: {name}"))
    for command in (["validate", "s.yaml"], ["run", "s.yaml", "--duration", "1",
                                             "--no-progress"]):
        _assert_bad_input(run_cli(command, cwd=work), "s.yaml:10:", "name:", "log file")
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["s.yaml", "work"]


BOOLEANS = {
    # pydantic took these for 1.0: every packet lost, a one-second flight, seed 1
    "loss_probability_on": (_mutate("radio: {loss_probability: 0.0", "radio: {loss_probability: on"),
                            ":44:", "radio.loss_probability"),
    "duration_yes": (_mutate("duration_s: 100", "duration_s: yes"), ":12:", "duration_s"),
    "seed_true": (_mutate("seed: 1", "seed: true"), ":13:", "seed"),
}


@pytest.mark.parametrize("case", sorted(BOOLEANS))
def test_a_boolean_where_a_number_belongs_is_bad_input(case: str, tmp_path: Path) -> None:
    text, line, field = BOOLEANS[case]
    _bad_run_writes_nothing(tmp_path, text, f"bad.yaml{line}", field, "YAML boolean")


TEXTS = {
    # pydantic converted each of these text values and the scenario flew: a gain copied
    # with its quotes, a rate, an agent id, a vector component, a profile value
    "gain_override_kp": (_mutate("controller: {type: pid}",
                                 'controller: {type: pid, speed: {kp: "0.02"}}'),
                         ":33:", "agents[0].controller.speed.kp"),
    "integration_hz": (_mutate("integration_hz: 500", 'integration_hz: "500"'), ":15:",
                       "rates.integration_hz"),
    "duration": (_mutate("duration_s: 100", "duration_s: '100'"), ":12:", "duration_s"),
    "agent_id": (_mutate("  - id: 2\n", '  - id: "2"\n'), ":34:", "agents[1].id"),
    "offset_component": (_mutate("main_m: [15.0, 0.0, 0.0]", 'main_m: ["15.0", 0.0, 0.0]'),
                         ":27:", "formation.offsets[1].main_m[0]"),
    "sine_amplitude": (_mutate("amplitude: 0.05", 'amplitude: "0.05"'), ":20:",
                       "reference.turn_rate_rps.amplitude"),
}


@pytest.mark.parametrize("case", sorted(TEXTS))
def test_a_number_given_as_text_is_bad_input(case: str, tmp_path: Path) -> None:
    text, line, field = TEXTS[case]
    _bad_run_writes_nothing(tmp_path, text, f"bad.yaml{line}", field,
                            "expected a number, got the text", "remove the quotes")


def test_infinity_as_text_is_bad_input_with_the_yaml_spelling(tmp_path: Path) -> None:
    # range_m: inf (not .inf) is text in YAML; pydantic made an unlimited range of it
    text = _mutate("radio: {loss_probability: 0.0", "radio: {range_m: inf, loss_probability: 0.0")
    _bad_run_writes_nothing(tmp_path, text, "bad.yaml:44:", "radio.range_m", "'inf'", ".inf")


def test_ints_and_exponents_for_float_fields_still_validate(tmp_path: Path) -> None:
    # an int for a float field is a number; so is a plain 5e-3, which PyYAML alone reads as
    # text (YAML 1.1): refusing text must not refuse them
    _validates(tmp_path, _mutate("radio: {loss_probability: 0.0, latency_s: 0.0}",
                                 "radio: {loss_probability: 0, latency_s: 5e-3}").replace(
        "controller: {type: pid}", "controller: {type: pid, speed: {kp: 2E-2, kd: 1}}", 1))


def test_an_oversized_input_is_refused_unread(tmp_path: Path) -> None:
    # /dev/zero (or a huge log passed by mistake) was read until the memory ran out; a file
    # past the limit stands in for it here
    big = tmp_path / "big.yaml"
    big.write_text(("#" * 1023 + "\n") * (17 * 1024))
    _assert_bad_input(run_cli(["validate", "big.yaml"], cwd=tmp_path), "big.yaml",
                      "larger than 16 MiB")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.yaml"]


def test_a_huge_bad_value_is_not_echoed_whole(tmp_path: Path) -> None:
    (tmp_path / "bad.yaml").write_text(_mutate("duration_s: 100", "duration_s: " + "x" * 100_000))
    err = _assert_bad_input(run_cli(["validate", "bad.yaml"], cwd=tmp_path), "bad.yaml:12:",
                            "duration_s")
    assert len(err) < 400, len(err)



LONG = "x" * 300  # longer than any file name a file system takes (255 bytes)


@pytest.fixture(scope="module")
def one_second_log(tmp_path_factory) -> Path:
    work = tmp_path_factory.mktemp("log")
    (work / "s.yaml").write_text(BASE)
    proc = run_cli(["run", "s.yaml", "--duration", "1", "--no-progress", "--out", "x.mcap"],
                   cwd=work)
    assert proc.returncode == 0, proc.stderr
    return work / "x.mcap"


@pytest.mark.parametrize("argv", [
    ["plot", LONG + ".mcap"], ["repair", LONG + ".mcap"],
    ["plot", "MCAP", "--out", LONG], ["repair", "MCAP", "--out", LONG + ".mcap"],
    ["sweep", "SCENARIO", "--seeds", "1", "--set", "duration_s=1", "--no-progress",
     "--out", LONG],
    ["solve", LONG + ".dpomdp", "--horizon", "2", "--solver", "exact"],
], ids=["plot", "repair", "plot_out", "repair_out", "sweep_out", "solve_model"])
def test_a_file_name_too_long_is_one_line(argv, one_second_log: Path, tmp_path: Path) -> None:
    """Each of these was an OSError traceback (exit 1) from a stat() of the name."""
    (tmp_path / "s.yaml").write_text(BASE)
    argv = [{"MCAP": str(one_second_log), "SCENARIO": "s.yaml"}.get(a, a) for a in argv]
    _assert_bad_input(run_cli(argv, cwd=tmp_path), "name too long")
