"""``formation schema``: the scenario files' JSON Schema, checked by an independent validator
(jsonschema) against the shipped scenarios and against the typed schema's own verdicts."""

from __future__ import annotations

import copy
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


@pytest.mark.parametrize("edit, path", [
    (_edit_unknown_key, ["agents", 0, "initial"]),
    (_edit_wrong_type, ["duration_s"]),
    (_edit_missing_key, ["agents", 1]),
    (_edit_negative, ["duration_s"]),
    (_edit_bad_controller, ["agents", 0, "controller"]),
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
