"""``formation schema``: the scenario files' JSON Schema, checked by an independent validator
(jsonschema) against the shipped scenarios and against the typed schema's own verdicts."""

from __future__ import annotations

import os
import stat
import json
from pathlib import Path

import jsonschema
import pytest
import yaml

from conftest import SCENARIOS, run_cli

SHIPPED = SCENARIOS / "scenario.schema.json"


@pytest.fixture(scope="module")
def validator() -> jsonschema.Draft202012Validator:
    schema = json.loads(SHIPPED.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def test_the_shipped_schema_is_what_the_command_prints() -> None:
    proc = run_cli(["schema"])
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == SHIPPED.read_text(), \
        "scenarios/scenario.schema.json is stale: formation schema --out scenarios/scenario.schema.json"


def test_every_shipped_scenario_passes_it(validator) -> None:
    scenarios = sorted(SCENARIOS.glob("*.yaml"))
    assert len(scenarios) >= 20
    for path in scenarios:
        errors = [f"{list(e.absolute_path)}: {e.message}"
                  for e in validator.iter_errors(yaml.safe_load(path.read_text()))]
        assert not errors, (path.name, errors)


def _edit_unknown_key(doc):
    doc["agents"][0]["initial"]["altitud_m"] = 100.0


def _edit_wrong_type(doc):
    doc["duration_s"] = "ten"


def _edit_missing_key(doc):
    del doc["agents"][1]["airframe"]


def _edit_negative(doc):
    doc["duration_s"] = -3.0


def _edit_bad_controller(doc):
    doc["agents"][0]["controller"] = {"type": "pid", "gain": 1}


def _edit_boolean_as_text(doc):
    doc["termination"] = {"continue_on_aircraft_loss": "yes"}


def _edit_controller_boolean_as_number(doc):
    doc["agents"][0]["controller"] = {"type": "pid", "feed_forward": 1}


def _edit_start_time_as_number(doc):
    doc["start_time_utc"] = 12345


@pytest.mark.parametrize("edit, path", [
    (_edit_unknown_key, ["agents", 0, "initial"]),
    (_edit_wrong_type, ["duration_s"]),
    (_edit_missing_key, ["agents", 1]),
    (_edit_negative, ["duration_s"]),
    (_edit_bad_controller, ["agents", 0, "controller"]),
    (_edit_boolean_as_text, ["termination", "continue_on_aircraft_loss"]),
    (_edit_controller_boolean_as_number, ["agents", 0, "controller"]),
    (_edit_start_time_as_number, ["start_time_utc"]),
])
def test_it_refuses_what_validate_refuses(validator, tmp_path, edit, path) -> None:
    doc = yaml.safe_load((SCENARIOS / "sine_pid.yaml").read_text())
    assert not list(validator.iter_errors(doc))
    edit(doc)
    errors = list(validator.iter_errors(doc))
    assert errors and list(errors[0].absolute_path) == path, errors
    scenario = tmp_path / "edited.yaml"
    scenario.write_text(yaml.safe_dump(doc, sort_keys=False))
    proc = run_cli(["validate", str(scenario)])
    assert proc.returncode == 2, proc.stdout + proc.stderr


def test_out_writes_the_file_and_refuses_a_folder(tmp_path: Path) -> None:
    out = tmp_path / "s.json"
    proc = run_cli(["schema", "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    assert out.read_text() == SHIPPED.read_text()
    assert not list(tmp_path.glob("*.partial"))
    proc = run_cli(["schema", "--out", str(tmp_path)])
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "--out is a directory" in proc.stderr and "Traceback" not in proc.stderr
    proc = run_cli(["schema", "--out", str(tmp_path / "no" / "s.json")])
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    assert not (tmp_path / "no").exists()


def test_python_options_null_passes_as_validate_accepts_it(validator, tmp_path) -> None:
    # `options:` with every option commented out is YAML's null, no options to validate
    # (a before-validator pydantic's schema did not show): the editor flagged a valid file
    text = (SCENARIOS / "sine_python.yaml").read_text()
    doc = yaml.safe_load(text)
    assert doc["agents"][0]["controller"]["options"]
    doc["agents"][0]["controller"]["options"] = None
    assert not [e.message for e in validator.iter_errors(doc)]
    edited = tmp_path / "sine_python.yaml"   # the factory named where it is
    edited.write_text(yaml.safe_dump(doc, sort_keys=False).replace(
        "controllers/pursuit.py", str(SCENARIOS / "controllers" / "pursuit.py")))
    proc = run_cli(["validate", str(edited)])
    assert proc.returncode == 0, proc.stdout + proc.stderr


def _one_line_refusal(proc, expected: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and "Traceback" not in proc.stderr, lines


def test_out_that_cannot_be_written_is_one_line(tmp_path: Path) -> None:
    # a folder named like the .partial (or any place not writable): was an OSError traceback
    (tmp_path / "s.json.partial").mkdir()
    _one_line_refusal(run_cli(["schema", "--out", str(tmp_path / "s.json")]), "cannot write")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json.partial"]


def test_out_that_is_a_fifo_is_refused(tmp_path: Path) -> None:
    # a FIFO (as a device, /dev/null): was replaced by a regular file
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    _one_line_refusal(run_cli(["schema", "--out", str(fifo)]), "not a regular file")
    assert stat.S_ISFIFO(fifo.lstat().st_mode)


def test_out_under_a_file_is_named_so(tmp_path: Path) -> None:
    # a file where the folder goes: said the folder "does not exist"
    (tmp_path / "afile").write_text("x")
    _one_line_refusal(run_cli(["schema", "--out", str(tmp_path / "afile" / "s.json")]),
                      "is not a folder")


def test_out_through_a_symlink_writes_its_file(tmp_path: Path) -> None:
    # a symlink: the file it names is written, the link stays (it was replaced by a copy)
    target = tmp_path / "real.json"
    target.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    proc = run_cli(["schema", "--out", str(link)])
    assert proc.returncode == 0, proc.stderr
    assert link.is_symlink() and target.read_text() == SHIPPED.read_text()


def test_a_full_disk_under_stdout_is_one_line(tmp_path: Path) -> None:
    """`formation schema > /dev/full` was an OSError traceback (any command's output on a
    full disk is written the same way)."""
    import subprocess
    import sys

    from conftest import REPO

    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "formation", "schema"], cwd=REPO,
                              stdout=full, stderr=subprocess.PIPE, text=True, timeout=120)
    assert proc.returncode == 1
    assert proc.stderr == "formation schema: cannot write: No space left on device\n"
