"""What the docs tell an author of a fleet other than the shipped three holds for five aircraft."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

FIVE_AT_TENS = """\
name: five_at_tens
duration_s: 5
seed: 1
start_time_utc: "2026-01-01T12:00:00Z"
rates: {integration_hz: 500, outer_loop_hz: 100, radio_hz: 10, log_hz: 50, scene_hz: 10}
origin: {latitude_deg: -15.7639, longitude_deg: -47.8706, altitude_msl_m: 1100.0}
reference:
  initial: {north_m: 0.0, east_m: 0.0, heading_deg: 0.0}
  speed_mps: 17.0
  turn_rate_rps: 0.0
  altitude_m: 100.0
formation:
  frame: reference
  margins: {eps_d_m: 10.0, eps_p_m: 10.0, eps_r_m: 35.0, eps_c_m: 100.0}
  offsets:
%(offsets)sagents:
%(agents)s"""


def _five_at_tens(tmp_path: Path) -> Path:
    points = [(15.0, 0.0), (0.0, -15.0), (0.0, 15.0), (-15.0, -30.0), (-15.0, 30.0)]
    offsets = "".join(f"    - {{agent: {10 * (k + 1)}, main_m: [{f}, {r}, 0.0]}}\n"
                      for k, (f, r) in enumerate(points))
    agents = "".join(
        f"  - id: {10 * (k + 1)}\n    airframe: ranger_ex\n"
        f"    initial: {{north_m: {f - 25.0}, east_m: {r}, altitude_m: 100.0, heading_deg: 0.0,"
        f" airspeed_mps: 17.0}}\n    controller: {{type: pid}}\n"
        for k, (f, r) in enumerate(points))
    path = tmp_path / "five.yaml"
    path.write_text(FIVE_AT_TENS % {"offsets": offsets, "agents": agents})
    return path


def _companion_base() -> int:
    text = (ROOT / "docs" / "mavlink.md").read_text()
    m = re.search(r"formation fly SCENARIO --agent N --source-system (\d+)\+N", text)
    assert m, "docs/mavlink.md no longer gives the companion's --source-system as BASE+N"
    return int(m.group(1))


@pytest.mark.parametrize("ids", [(1, 2, 3, 4, 5), (10, 20, 30, 40, 50)])
def test_companion_source_system_recipe_fits_a_five_aircraft_fleet(ids):
    # 250+N gave agent 5 the ground stations' id 255 (ArduPlane's default SYSID_MYGCS) and
    # agent 10 an id fly refuses
    base = _companion_base()
    for n in ids:
        assert 1 <= base + n <= 254, (n, base + n)
        assert base + n not in ids


def test_companion_recipe_for_agent_50_passes_flys_own_check(tmp_path):
    scenario = _five_at_tens(tmp_path)
    source = _companion_base() + 50
    r = subprocess.run(
        [sys.executable, "-m", "formation.cli", "fly", str(scenario), "--agent", "50",
         "--source-system", str(source), "--mavlink", "udpout:127.0.0.1:9", "--wait", "0.3"],
        capture_output=True, text=True, timeout=60, cwd=tmp_path)
    # no vehicle answers here: fly gets past its checks and waits for telemetry in vain
    assert "--source-system" not in r.stderr, r.stderr
    assert r.returncode == 1, (r.returncode, r.stderr)
    assert "no telemetry from aircraft [50]" in r.stdout + r.stderr
