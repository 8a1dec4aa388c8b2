"""Controller config schema and the controller factory (formation/control/config.py)."""

from __future__ import annotations

import json
import math

import pytest
from pydantic import TypeAdapter, ValidationError

from control_support import DATA, LIMITS, SPEED_GAINS, TURN_GAINS
from formation.control.config import ControllerConfig, make_controller
from formation.control.detached import DetachedController
from formation.control.hybrid import HybridController
from formation.errors import ConfigError

ADAPTER = TypeAdapter(ControllerConfig)


def parse(doc):
    return ADAPTER.validate_python(doc)


def build(doc, agent_id=1, ids=(1, 2, 3), base_dir=DATA, **kw):
    return make_controller(parse(doc), agent_id=agent_id, agent_ids=list(ids),
                           gains_speed=SPEED_GAINS, gains_turn=TURN_GAINS, limits=LIMITS,
                           base_dir=base_dir, seed=0, outer_dt_s=0.01, **kw)


def test_defaults_cite_the_seed():
    c = parse({"type": "hybrid", "policy": "p.json"})
    assert c.decision_period_s == 1.0
    assert (c.alpha_v_base_mps2, c.alpha_w_base_rps2, c.alpha_d_base_mps2) == \
        (1.0, 2 * math.pi / 100, 0.5)
    d = parse({"type": "decpomdp", "policy": "p.json"})
    assert d.omega_b_rps == 0.05 and d.v0_mps is None and d.formation_points == "all"


def test_unknown_type_is_a_pydantic_error():
    with pytest.raises(ValidationError) as exc:
        parse({"type": "lqr"})
    assert "type" in str(exc.value)


@pytest.mark.parametrize("doc", [
    {"type": "pid", "kp": 1.0},                                   # gains belong in speed/turn
    {"type": "pid", "speed": {"kp": 1.0, "gain": 2.0}},           # unknown override key
    {"type": "hybrid"},                                           # policy missing
    {"type": "hybrid", "policy": "p.json", "decision_period_s": 0.0},
    {"type": "pid", "orbit": {"turn_rate_fraction": 1.5}},
    {"type": "decpomdp", "policy": "p.json", "v_b": 3.0},         # units in key names
])
def test_schema_rejects(doc):
    with pytest.raises(ValidationError):
        parse(doc)


def test_factory_builds_each_type_and_applies_gain_overrides():
    c = build({"type": "pid", "speed": {"kp": 0.9, "output_max": 2.0}})
    assert isinstance(c, HybridController) and c.policy is None
    assert c.pid_v.kp == 0.9 and c.pid_v.output_max == 2.0
    assert c.pid_v.ki == SPEED_GAINS.ki and c.pid_w.kp == TURN_GAINS.kp
    h = build({"type": "hybrid", "policy": "control_hybrid_tree_3agents.json"})
    assert isinstance(h, HybridController) and h.policy is not None
    d = build({"type": "decpomdp", "policy": "control_detached_tree_3agents.json"}, agent_id=3)
    assert isinstance(d, DetachedController)


def test_policy_for_another_fleet_size_is_a_config_error_on_the_policy_field():
    with pytest.raises(ConfigError) as exc:
        build({"type": "hybrid", "policy": "control_hybrid_tree_2agents.json"})
    assert exc.value.field == "policy"
    assert "2 agents" in str(exc.value) and "3" in str(exc.value)
    assert exc.value.source.endswith("control_hybrid_tree_2agents.json")


def test_policy_for_the_other_model_is_a_config_error():
    with pytest.raises(ConfigError, match="actions") as exc:
        build({"type": "hybrid", "policy": "control_detached_tree_3agents.json"})
    assert exc.value.field == "policy"
    with pytest.raises(ConfigError, match="actions"):
        build({"type": "decpomdp", "policy": "control_hybrid_tree_3agents.json"})


def test_policy_with_wrong_observation_count(tmp_path):
    doc = json.loads((DATA / "control_hybrid_tree_3agents.json").read_text())
    doc["observations"] = [o[:7] for o in doc["observations"]]
    for a in doc["agents"]:
        del a["tree"]["7"]
    (tmp_path / "p.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="7 observations"):
        build({"type": "hybrid", "policy": "p.json"}, base_dir=tmp_path)


def test_missing_or_malformed_policy_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read") as exc:
        build({"type": "hybrid", "policy": "absent.json"}, base_dir=tmp_path)
    assert exc.value.field == "policy"
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ConfigError, match="not JSON") as exc:
        build({"type": "hybrid", "policy": "bad.json"}, base_dir=tmp_path)
    assert exc.value.line == 1


def test_bad_gain_override_and_unknown_agent():
    with pytest.raises(ConfigError) as exc:
        build({"type": "pid", "turn": {"output_min": 1.0, "output_max": 0.0}})
    assert exc.value.field == "turn"
    with pytest.raises(ConfigError, match="not in the fleet"):
        build({"type": "pid"}, agent_id=9)


def test_field_prefix():
    with pytest.raises(ConfigError) as exc:
        build({"type": "hybrid", "policy": "control_hybrid_tree_2agents.json"},
              field_prefix="agents.0.controller")
    assert exc.value.field == "agents.0.controller.policy"


def test_incomplete_tree_is_refused_before_flight(tmp_path):
    doc = json.loads((DATA / "control_detached_tree_3agents.json").read_text())
    del doc["agents"][1]["tree"]["2"]
    (tmp_path / "p.json").write_text(json.dumps(doc))
    build({"type": "decpomdp", "policy": "p.json"}, agent_id=1, base_dir=tmp_path)  # agent 0 ok
    with pytest.raises(ConfigError, match="history '2'") as exc:
        build({"type": "decpomdp", "policy": "p.json"}, agent_id=2, base_dir=tmp_path)
    assert exc.value.field == "policy"


def test_malformed_policy_names_the_field_inside_the_file(tmp_path):
    doc = json.loads((DATA / "control_hybrid_tree_3agents.json").read_text())
    doc["kind"] = "graph"
    (tmp_path / "p.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="kind") as exc:
        build({"type": "hybrid", "policy": "p.json"}, base_dir=tmp_path)
    assert exc.value.field == "policy"
