"""``formation tune``: tables for both shipped airframes, and ``--auto`` from deliberately poor
gains on a copy of an airframe reaching the inner-loop step specs (real JSBSim throughout)."""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
from pathlib import Path

import pytest
import yaml

from conftest import REPO
from job_support import run_job_cli

# Poor starting gains for the Ranger EX: the airspeed step never settles, the altitude step
# takes 25 s, the turn rate misses its steady state by 7 % (checked below before tuning).
POOR_RANGER_GAINS = {"speed_kp": 0.03, "speed_ki": 0.005, "alt_kp": 0.12, "climb_kp": 0.015,
                     "climb_ki": 0.005, "roll_kp": 0.1, "turn_ki": 0.01}


def _tune(argv: list[str], capsys) -> tuple[int, str]:
    from formation.tune import configure, execute

    parser = argparse.ArgumentParser()
    configure(parser)
    code = execute(parser.parse_args(argv))
    return code, capsys.readouterr().out


def test_tune_ranger_ex_prints_its_table(tmp_path, capsys) -> None:
    png = tmp_path / "r.png"
    code, out = _tune(["ranger_ex", "--workers", "2", "--no-progress", "--png", str(png)], capsys)
    assert code == 0, out
    for row in ("airspeed +3 m/s", "turn rate 0 -> 0.1 rad/s", "altitude +20 m", "join", "turn"):
        assert row in out
    for col in ("rise s", "overshoot", "settle s", "ss error", "IAE", "saturated s"):
        assert col in out
    assert out.count("PASS") == 3 and "along_track" in out and "cross_track" in out
    # the reference turn is a disturbance: no rise time, which is not "never"
    turn_rows = [line.split() for line in out.splitlines() if line.startswith("turn   ")]
    assert len(turn_rows) == 2 and all(row[2] == "-" for row in turn_rows), turn_rows
    assert png.stat().st_size > 10_000


def test_tune_aerosonde_json_agrees_with_formation_steps(tmp_path, capsys) -> None:
    from formation.airframe import load_airframe
    from formation.stepresponse import all_steps

    code, out = _tune(["aerosonde", "--json", "--workers", "2", "--no-progress",
                       "--png", str(tmp_path / "a.png")], capsys)
    assert code == 0
    report = json.loads(out)
    rows = {r["channel"]: r for r in report["before"] if r["manoeuvre"] not in ("join", "turn")}
    steps = {m.channel: m for m in all_steps(load_airframe("aerosonde"))}
    assert rows["airspeed"]["settling_time_s"] == pytest.approx(steps["airspeed"].settling_time_s)
    assert rows["airspeed"]["overshoot_pct"] == pytest.approx(steps["airspeed"].overshoot_pct)
    assert rows["turn_rate"]["rise_time_s"] == pytest.approx(steps["turn_rate"].rise90_time_s)
    assert rows["turn_rate"]["steady_state_error_pct"] == pytest.approx(
        steps["turn_rate"].steady_state_error_pct)
    assert rows["altitude"]["settling_time_s"] == pytest.approx(steps["altitude"].settling_time_s)
    assert rows["altitude"]["overshoot_m"] == pytest.approx(steps["altitude"].overshoot_m)
    assert all(not r["failures"] for r in rows.values())
    join = [r for r in report["before"] if r["manoeuvre"] == "join"]
    assert {r["channel"] for r in join} == {"along_track", "cross_track"}
    assert all(r["iae_m_s"] > 0 and r["lost"] is None for r in join)
    # every figure names its unit: the IAE (unit x s) and the overshoot carried theirs in a
    # separate "unit" field, the steady-state error in "steady_state_unit" (% or m)
    units = {"airspeed": ("mps", "m", "pct"), "turn_rate": ("rps", "rad", "pct"),
             "altitude": ("m", "m_s", "pct"), "along_track": ("m", "m_s", "m"),
             "cross_track": ("m", "m_s", "m")}
    for r in report["before"]:
        u, iae, sse = units[r["channel"]]
        want = {f"step_{u}", f"overshoot_{u}", "overshoot_pct", f"iae_{iae}",
                f"steady_state_error_{sse}"}
        assert want <= set(r), (r["channel"], sorted(r))
        assert not {"step", "overshoot", "iae", "steady_state_error", "steady_state_unit"} & set(r)
        if r["channel"] in ("airspeed", "turn_rate", "altitude"):
            assert f"final_value_{u}" in r["extra"] and "final_value" not in r["extra"], r["extra"]
    assert rows["altitude"]["extra"]["final_value_m"] == pytest.approx(
        steps["altitude"].final_value_m)


@pytest.fixture
def poor_ranger(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "aircraft"
    root.mkdir()
    shutil.copytree(REPO / "aircraft" / "ranger_ex", root / "ranger_ex")
    shutil.copytree(REPO / "aircraft" / "systems", root / "systems")
    gains = root / "ranger_ex" / "gains.yaml"
    text = gains.read_text()
    for key, value in POOR_RANGER_GAINS.items():
        text, n = re.subn(rf"^(  {key}:\s*)[^\s#]+", rf"\g<1>{value}", text, flags=re.M)
        assert n == 1, key
    gains.write_text(text)
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(root))
    return root


def test_auto_from_poor_gains_meets_the_step_specs(poor_ranger, tmp_path, capsys) -> None:
    from formation.airframe import load_airframe
    from formation.stepresponse import all_steps

    assert not all(m.passed for m in all_steps(load_airframe("ranger_ex")))
    gains_file = poor_ranger / "ranger_ex" / "gains.yaml"
    poor_text = gains_file.read_text()
    code, out = _tune(["ranger_ex", "--auto", "--write", "--budget", "40", "--wind-seeds", "1",
                       "--workers", "2", "--no-outer", "--no-progress",
                       "--png", str(tmp_path / "auto.png")], capsys)
    assert code == 0, out
    # the independent measurement of `formation steps`, on the file tune wrote
    tuned = load_airframe("ranger_ex")
    metrics = all_steps(tuned)
    assert all(m.passed for m in metrics), [m.failures for m in metrics]
    backups = list(gains_file.parent.glob("gains.yaml.bak-*"))
    assert len(backups) == 1 and backups[0].read_text() == poor_text
    new = yaml.safe_load(gains_file.read_text())["inner_loop"]
    assert any(new[k] != v for k, v in POOR_RANGER_GAINS.items())
    assert "-  speed_kp: 0.03" in out and "+  speed_kp:" in out     # the printed difference
    assert "# the atan(V w / g) feed-forward" in gains_file.read_text()  # comments kept
    assert (tmp_path / "auto.png").stat().st_size > 10_000


def test_auto_runs_on_ray(poor_ranger, tmp_path, capsys) -> None:
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'formation[ray]')")
    code, out = _tune(["ranger_ex", "--auto", "--gains", "speed_kp,speed_ki", "--budget", "6",
                       "--wind-seeds", "0", "--backend", "ray", "--workers", "2", "--no-outer",
                       "--no-progress", "--png", str(tmp_path / "ray.png")], capsys)
    assert "longitudinal J" in out and "not written" in out
    assert not list((poor_ranger / "ranger_ex").glob("gains.yaml.bak-*"))


@pytest.mark.parametrize("args, expected", [
    (["no_such_plane"], "unknown airframe 'no_such_plane'"),
    (["ranger_ex", "--write"], "--write needs --auto"),
    (["ranger_ex", "--auto", "--gains", "bank_max_rad"], "is a limit, not a gain"),
    (["ranger_ex", "--auto", "--seed", "-1"], "--seed must not be negative"),
    # an empty list (an unset shell variable) searched, and with --write changed, every default
    (["ranger_ex", "--auto", "--gains", ""], "--gains names no gain"),
    (["ranger_ex", "--auto", "--loop", "outer", "--gains", ""], "--gains names no gain"),
    # without --auto these were ignored without a word
    (["ranger_ex", "--gains", "speed_kp"], "--gains needs --auto"),
    (["ranger_ex", "--loop", "outer"], "--loop outer needs --auto"),
    (["ranger_ex", "--auto", "--backend", "ray", "--address", "127.0.0.1:1"], "unreachable"),
])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, args, expected) -> None:
    if "ray" in args:
        pytest.importorskip("ray", reason="Ray is not installed: the missing-Ray error applies")
    png = tmp_path / "t.png"
    proc = run_job_cli("tune", [*args, "--png", str(png)], cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], proc.stderr
    assert not png.exists() and not list(tmp_path.iterdir())


@pytest.mark.parametrize("case", ["directory", "under_a_file", "default_under_a_file"])
def test_unwritable_png_is_refused_before_any_flight(tmp_path, case) -> None:
    """Found after the flights, a bad --png lost the figure (and left a .partial.png);
    with --auto --write the gains file had already changed (see the next test)."""
    (tmp_path / "afile").write_text("keep")
    args = ["ranger_ex", "--no-progress"]
    if case == "directory":
        (tmp_path / "pngdir").mkdir()
        args += ["--png", str(tmp_path / "pngdir")]
    elif case == "under_a_file":
        args += ["--png", str(tmp_path / "afile" / "t.png")]
    else:  # the default, logs/tune-ranger_ex.png, where logs is a file
        (tmp_path / "logs").write_text("keep")
    before = sorted(tmp_path.rglob("*"))
    proc = run_job_cli("tune", args, cwd=tmp_path, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "png: --png " in lines[0], proc.stderr
    assert sorted(tmp_path.rglob("*")) == before


def test_auto_write_with_a_bad_png_leaves_the_gains_file_alone(poor_ranger, tmp_path) -> None:
    gains_file = poor_ranger / "ranger_ex" / "gains.yaml"
    text = gains_file.read_text()
    (tmp_path / "pngdir").mkdir()
    proc = run_job_cli("tune", ["ranger_ex", "--auto", "--write", "--gains", "speed_kp",
                                "--budget", "2", "--wind-seeds", "0", "--no-outer",
                                "--workers", "1", "--no-progress",
                                "--png", str(tmp_path / "pngdir")], cwd=tmp_path, timeout=120)
    assert proc.returncode == 2 and "--png is a directory" in proc.stderr, proc.stderr
    assert gains_file.read_text() == text
    assert sorted(p.name for p in gains_file.parent.glob("gains.yaml*")) == ["gains.yaml"]
    assert not list(tmp_path.glob("*.partial.png"))


def test_auto_outer_loop_writes_the_flow_style_pid_line(tmp_path, monkeypatch, capsys) -> None:
    root = tmp_path / "aircraft"
    shutil.copytree(REPO / "aircraft" / "ranger_ex", root / "ranger_ex")
    shutil.copytree(REPO / "aircraft" / "systems", root / "systems")
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(root))
    gains_file = root / "ranger_ex" / "gains.yaml"
    # a speed PID far too soft to catch up with its point: the search must move it
    text = re.sub(r"(speed: \{kp: )[^,]+", r"\g<1>0.01", gains_file.read_text())
    gains_file.write_text(text)
    code, out = _tune(["ranger_ex", "--auto", "--loop", "outer", "--gains",
                       "outer_loop.speed.kp", "--budget", "5", "--wind-seeds", "0", "--write",
                       "--workers", "2", "--no-progress", "--png", str(tmp_path / "o.png")],
                      capsys)
    assert "outer        J" in out and "join" in out
    new = yaml.safe_load(gains_file.read_text())["outer_loop"]["speed"]
    assert new["kp"] != 0.01 and new["kd"] == yaml.safe_load(text)["outer_loop"]["speed"]["kd"]
    assert "-  speed: {kp: 0.01," in out
    assert len(list(gains_file.parent.glob("gains.yaml.bak-*"))) == 1


def test_an_airframe_that_cannot_trim_at_cruise_is_refused_in_one_line(tmp_path) -> None:
    """Every manoeuvre starts from trim at the cruise airspeed: below the stall, each job
    failed on its own and the command ended in a matplotlib traceback (no panel to draw);
    with --auto a search of candidates that all cost LOST_COST ran first."""
    root = tmp_path / "aircraft"
    shutil.copytree(REPO / "aircraft" / "ranger_ex", root / "ranger_ex")
    shutil.copytree(REPO / "aircraft" / "systems", root / "systems")
    gains_file = root / "ranger_ex" / "gains.yaml"
    text = gains_file.read_text().replace("airspeed_min_mps: 13.5", "airspeed_min_mps: 5.0")
    text = text.replace("cruise_airspeed_mps: 16.0", "cruise_airspeed_mps: 7.0")
    gains_file.write_text(text)
    png = tmp_path / "t.png"
    proc = run_job_cli("tune", ["ranger_ex", "--auto", "--write", "--no-progress",
                                "--png", str(png)], cwd=tmp_path, timeout=120,
                       env={"FORMATION_AIRCRAFT_PATH": str(root)})
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot trim level flight at 7.00 m/s" in lines[0], proc.stderr
    assert "cruise_airspeed_mps" in lines[0]
    assert not png.exists() and gains_file.read_text() == text
    assert sorted(p.name for p in gains_file.parent.glob("gains.yaml*")) == ["gains.yaml"]


def test_write_edits_a_block_style_outer_loop(tmp_path) -> None:
    """The outer-loop PIDs written one key per line (as YAML is usually written) could not be
    edited: `--loop outer --write` searched, then failed with nothing written."""
    from formation.airframe import load_airframe
    from formation.tune import write_gains

    root = tmp_path / "aircraft"
    shutil.copytree(REPO / "aircraft" / "ranger_ex", root / "ranger_ex")
    shutil.copytree(REPO / "aircraft" / "systems", root / "systems")
    gains_file = root / "ranger_ex" / "gains.yaml"
    flow = "  speed: {kp: 0.2, ki: 0.0, kd: 0.5, n_f: 100.0, output_min: -4.0, output_max: 4.0}\n"
    block = ("  speed:            # along-track\n    kp: 0.2   # per m\n    ki: 0.0\n"
             "    kd: 0.5\n    n_f: 100.0\n    output_min: -4.0\n    output_max: 4.0\n")
    text = gains_file.read_text()
    assert flow in text
    gains_file.write_text(text.replace(flow, block))
    path, backup, diff = write_gains(load_airframe("ranger_ex", root=root),
                                     {"outer_loop.speed.kp": 0.35, "outer_loop.turn.kd": 0.25,
                                      "roll_kp": 2.5})
    new = path.read_text()
    assert "    kp: 0.35   # per m\n" in new and "  speed:            # along-track\n" in new
    assert "turn: {kp: 1.0, ki: 0.0, kd: 0.25," in new and "  roll_kp: 2.5\n" in new
    assert "    kd: 0.5\n" in new          # the speed channel's kd is not the turn's
    af = load_airframe("ranger_ex", root=root)
    assert (af.gains.speed.kp, af.gains.speed.kd, af.gains.turn.kd) == (0.35, 0.5, 0.25)
    assert backup.read_text() == text.replace(flow, block)


def test_write_refuses_a_layout_it_cannot_edit_before_the_search(tmp_path) -> None:
    """An inner_loop written as one flow mapping was found uneditable only after the whole
    search (minutes with the default budget), in a message naming no file."""
    root = tmp_path / "aircraft"
    shutil.copytree(REPO / "aircraft" / "ranger_ex", root / "ranger_ex")
    shutil.copytree(REPO / "aircraft" / "systems", root / "systems")
    gains_file = root / "ranger_ex" / "gains.yaml"
    doc = yaml.safe_load(gains_file.read_text())
    text = ("inner_loop: " + json.dumps(doc["inner_loop"]) + "\n"
            + yaml.safe_dump({k: doc[k] for k in ("outer_loop", "limits")}))
    gains_file.write_text(text)
    png = tmp_path / "t.png"
    proc = run_job_cli("tune", ["ranger_ex", "--auto", "--write", "--no-outer", "--workers", "1",
                                "--no-progress", "--png", str(png)], cwd=tmp_path, timeout=60,
                       env={"FORMATION_AIRCRAFT_PATH": str(root)})
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{gains_file.resolve()}: " in lines[0], proc.stderr
    assert "cannot find the lines of" in lines[0] and "speed_kp" in lines[0]
    assert gains_file.read_text() == text and not png.exists()
    assert sorted(p.name for p in gains_file.parent.glob("gains.yaml*")) == ["gains.yaml"]


def _airframe_copy(tmp_path) -> Path:
    root = tmp_path / "aircraft"
    shutil.copytree(REPO / "aircraft" / "ranger_ex", root / "ranger_ex")
    shutil.copytree(REPO / "aircraft" / "systems", root / "systems")
    return root


def test_write_that_would_not_load_leaves_the_gains_file_alone(tmp_path) -> None:
    """The edited file was checked only after it had replaced gains.yaml: a value it refuses
    left the airframe unloadable (and a backup to restore by hand)."""
    from formation.airframe import load_airframe
    from formation.errors import AirframeError
    from formation.tune import write_gains

    root = _airframe_copy(tmp_path)
    gains_file = root / "ranger_ex" / "gains.yaml"
    text = gains_file.read_text()
    with pytest.raises(AirframeError) as err:
        write_gains(load_airframe("ranger_ex", root=root), {"bank_max_rad": -0.5})
    assert "would not load" in str(err.value) and err.value.field == "inner_loop.bank_max_rad"
    assert str(gains_file) in str(err.value) and ".partial" not in str(err.value)
    assert gains_file.read_text() == text
    assert sorted(p.name for p in gains_file.parent.glob("gains.yaml*")) == ["gains.yaml"]
    load_airframe("ranger_ex", root=root)


def test_write_keeps_the_gains_file_mode(tmp_path) -> None:
    """The new file was created with the default mode: a group-writable gains.yaml shared in
    a lab's airframe folder stopped being writable by the group after one --write."""
    from formation.airframe import load_airframe
    from formation.tune import write_gains

    root = _airframe_copy(tmp_path)
    gains_file = root / "ranger_ex" / "gains.yaml"
    gains_file.chmod(0o664)
    old_umask = os.umask(0o022)
    try:
        path, backup, _ = write_gains(load_airframe("ranger_ex", root=root), {"roll_kp": 2.5})
    finally:
        os.umask(old_umask)
    assert path.stat().st_mode & 0o777 == 0o664 and backup.stat().st_mode & 0o777 == 0o664
    assert load_airframe("ranger_ex", root=root).gains.inner_loop["roll_kp"] == 2.5


def test_help_says_where_the_airframe_is_looked_up(capsys) -> None:
    """`formation steps --help` and `envelope --help` name $FORMATION_AIRCRAFT_PATH; tune's
    said "a folder under the aircraft root" and not how to fly a folder of one's own."""
    from formation.cli import main

    with pytest.raises(SystemExit) as info:
        main(["tune", "--help"])
    assert info.value.code == 0
    assert "$FORMATION_AIRCRAFT_PATH" in " ".join(capsys.readouterr().out.split())


def _install_layout(tmp_path: Path) -> Path:
    """formation/ and formation_aircraft/ copied as pip lays them out in site-packages."""
    site = tmp_path / "site"
    for folder, target in (("formation", "formation"), ("aircraft", "formation_aircraft")):
        shutil.copytree(REPO / folder, site / target,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return site


def _tune_write_speed_kp(tmp_path: Path, env: dict):
    """``tune ranger_ex --auto --write`` on one gain and a 2-run budget, figure to t.png."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "formation", "tune", "ranger_ex", "--auto",
                           "--write", "--gains", "speed_kp", "--budget", "2", "--wind-seeds",
                           "0", "--no-outer", "--workers", "1", "--no-progress",
                           "--png", str(tmp_path / "t.png")], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)


def test_write_refuses_the_installed_package_copy(tmp_path) -> None:
    """After `pip install .` the airframes are found in site-packages when
    FORMATION_AIRCRAFT_PATH is unset: --write tuned and rewrote that copy, which the next
    install replaces (and which other users of the environment share)."""
    site = _install_layout(tmp_path)
    gains_file = site / "formation_aircraft" / "ranger_ex" / "gains.yaml"
    text = gains_file.read_text()
    env = {k: v for k, v in os.environ.items() if k != "FORMATION_AIRCRAFT_PATH"}
    env["PYTHONPATH"] = str(site)
    png = tmp_path / "t.png"
    proc = _tune_write_speed_kp(tmp_path, env)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "installed package's copy" in lines[0], proc.stderr
    assert "FORMATION_AIRCRAFT_PATH" in lines[0] and str(gains_file.parent) in lines[0]
    assert gains_file.read_text() == text and not png.exists()
    assert sorted(p.name for p in gains_file.parent.glob("gains.yaml*")) == ["gains.yaml"]


def test_write_refuses_the_installed_copy_through_a_link_in_a_root_of_ones_own(
        tmp_path) -> None:
    """README: "copy aerosonde/ranger_ex there too to keep them"; done with ``ln -s`` into
    site-packages, the root was the user's own and --write tuned and rewrote the installed
    copy through the link: the check compared the root, not the file to be replaced."""
    site = _install_layout(tmp_path)
    installed = site / "formation_aircraft" / "ranger_ex"
    text = (installed / "gains.yaml").read_text()
    own = tmp_path / "airframes"
    shutil.copytree(REPO / "aircraft" / "systems", own / "systems")
    (own / "ranger_ex").symlink_to(installed, target_is_directory=True)
    env = dict(os.environ, PYTHONPATH=str(site), FORMATION_AIRCRAFT_PATH=str(own))
    png = tmp_path / "t.png"
    proc = _tune_write_speed_kp(tmp_path, env)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "installed package's copy" in lines[0], proc.stderr
    assert str(installed) in lines[0], lines[0]
    assert (installed / "gains.yaml").read_text() == text and not png.exists()
    assert sorted(p.name for p in installed.glob("gains.yaml*")) == ["gains.yaml"]


def test_write_refuses_a_gains_file_edited_while_tune_ran(poor_ranger, tmp_path) -> None:
    """The file was read again at the end and the tuned values merged into it: a value the
    user had edited by hand meanwhile was undone, or the file held a combination the search
    never flew, under an "after" table measured on the old one."""
    import subprocess
    import sys

    gains_file = poor_ranger / "ranger_ex" / "gains.yaml"
    env = dict(os.environ, PYTHONPATH=str(REPO), FORMATION_AIRCRAFT_PATH=str(poor_ranger))
    proc = subprocess.Popen([sys.executable, "-m", "formation", "tune", "ranger_ex", "--auto",
                             "--write", "--gains", "speed_kp", "--budget", "15",
                             "--wind-seeds", "0", "--no-outer", "--workers", "1",
                             "--png", str(tmp_path / "t.png")], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stderr.readline()          # the first generation has been flown
        assert "longitudinal: 5/" in first, first
        edited = gains_file.read_text().replace("  roll_kp: 0.1", "  roll_kp: 0.15")
        assert edited != gains_file.read_text()
        gains_file.write_text(edited)
        out, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 2, first + err
    lines = [ln for ln in err.strip().splitlines() if "done" not in ln]
    assert len(lines) == 1 and "changed while tune ran, not written" in lines[0], err
    assert "The search found: speed_kp " in lines[0]
    assert gains_file.read_text() == edited
    assert sorted(p.name for p in gains_file.parent.glob("gains.yaml*")) == ["gains.yaml"]


def test_json_report_of_a_lost_aircraft_is_strict_json(tmp_path, monkeypatch, capsys) -> None:
    """A lost aircraft's figures are NaN, printed as the bare word NaN: not JSON, so jq or
    JavaScript refused the whole report."""
    root = _airframe_copy(tmp_path)
    gains = root / "ranger_ex" / "gains.yaml"
    text, n = re.subn(r"^(  pitch_kp:\s*)[^\s#]+", r"\g<1>-8.0", gains.read_text(), flags=re.M)
    assert n == 1
    gains.write_text(text)
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(root))
    code, out = _tune(["ranger_ex", "--json", "--no-outer", "--workers", "2", "--no-progress",
                       "--png", str(tmp_path / "l.png")], capsys)
    assert code == 1

    def refuse(constant):
        raise AssertionError(f"{constant} in the JSON report")

    report = json.loads(out, parse_constant=refuse)
    lost = [r for r in report["before"] if r["lost"]]
    iae = {"airspeed": "iae_m", "turn_rate": "iae_rad", "altitude": "iae_m_s"}
    assert lost and all(r[iae[r["channel"]]] is None for r in lost)


def test_write_through_a_symlinked_gains_file_updates_the_linked_file(tmp_path) -> None:
    """os.replace on the link replaced the link: the linked file (a shared copy) kept the
    old gains and the airframe went on with a private copy."""
    from formation.airframe import load_airframe
    from formation.tune import write_gains

    root = _airframe_copy(tmp_path)
    shared = tmp_path / "shared"
    shared.mkdir()
    link = root / "ranger_ex" / "gains.yaml"
    target = shared / "ranger_ex-gains.yaml"
    link.rename(target)
    link.symlink_to(target)
    path, backup, _ = write_gains(load_airframe("ranger_ex", root=root), {"roll_kp": 2.5})
    assert link.is_symlink() and link.resolve() == target.resolve()
    assert "  roll_kp: 2.5\n" in target.read_text() and backup.parent == shared.resolve()
    assert load_airframe("ranger_ex", root=root).gains.inner_loop["roll_kp"] == 2.5


def test_write_leaves_another_writers_temporary_alone(tmp_path) -> None:
    """The temporary was always gains.yaml.partial: a second tune --write on the same file
    truncated, replaced or removed the first one's while it was being checked."""
    from formation.airframe import load_airframe
    from formation.tune import write_gains

    root = _airframe_copy(tmp_path)
    other = root / "ranger_ex" / "gains.yaml.partial"
    other.write_text("another writer's file\n")
    path, _, _ = write_gains(load_airframe("ranger_ex", root=root), {"roll_kp": 2.5})
    assert other.read_text() == "another writer's file\n"
    assert "  roll_kp: 2.5\n" in path.read_text()
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".partial") and p != other]


@pytest.mark.parametrize("anchored", ["inner", "flow"])
def test_write_refuses_an_anchored_value_before_the_search(tmp_path, anchored) -> None:
    """`speed_kp: &k 1.46` (which the loader reads as 1.46) was edited into "1.46 1.46", and
    the check of the edit ended `tune --auto --write` in a ValueError traceback. Now one line
    names the file, line and key, before any flight, and nothing is written."""
    root = _airframe_copy(tmp_path)
    gains_file = root / "ranger_ex" / "gains.yaml"
    text = gains_file.read_text()
    if anchored == "inner":
        old = re.search(r"\n(  speed_kp: )(\S+)", text)
        args, key = ["--no-outer"], "inner_loop.speed_kp"
    else:
        old = re.search(r"\n(  turn: \{kp: )([^,]+)", text)
        args, key = ["--loop", "outer", "--gains", "outer_loop.turn.kp"], "outer_loop.turn.kp"
    edited = text.replace(old.group(0), f"\n{old.group(1)}&k {old.group(2)}")
    line = edited[:edited.index("&k")].count("\n") + 1
    gains_file.write_text(edited)
    proc = run_job_cli("tune", ["ranger_ex", "--auto", "--write", "--workers", "1",
                                "--no-progress", *args], cwd=tmp_path, timeout=60,
                       env={"FORMATION_AIRCRAFT_PATH": str(root)})
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines == [f"formation tune: {gains_file.resolve()}:{line}: {key}: gains file: cannot edit {key}: its "
                     "value carries a YAML anchor, alias or tag; write the number itself"], \
        proc.stderr
    assert gains_file.read_text() == edited
    assert sorted(p.name for p in gains_file.parent.glob("gains.yaml*")) == ["gains.yaml"]
