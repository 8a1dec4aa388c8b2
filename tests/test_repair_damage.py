"""formation repair on real simulator logs: --in-place on a symlink."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from formation import repair as repair_cmd
from formation.errors import FormationError

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mcap_check  # noqa: E402
from conftest import SCENARIOS  # noqa: E402


def _repair_cli(argv: list[str], capsys) -> tuple[int, str, list[str]]:
    """Exit code, stdout and stderr lines of ``formation repair ARGV``, as formation.cli.main
    maps them (test_log's helper, keeping stdout)."""
    import argparse

    parser = argparse.ArgumentParser()
    repair_cmd.configure(parser)
    try:
        code = repair_cmd.execute(parser.parse_args(argv))
        captured = capsys.readouterr()
        out, err = captured.out, captured.err
    except FormationError as exc:
        code, out, err = exc.exit_code, capsys.readouterr().out, f"formation repair: {exc}"
    return code, out.strip(), err.strip().splitlines()


@pytest.fixture(scope="module")
def real_log(tmp_path_factory):
    """A 6 s sine_pid flight of the real simulator: a chunk per simulated second."""
    from formation.commands.run import apply_overrides
    from formation.orchestrator import Simulation
    from formation.scenario import load_scenario

    path = tmp_path_factory.mktemp("real") / "flight.mcap"
    loaded = apply_overrides(load_scenario(SCENARIOS / "sine_pid.yaml"), seed=None,
                             duration_s=6.0)
    assert Simulation(loaded, log_path=path, log_writer="inline").run().status.value \
        == "completed"
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 6
    full = mcap_check.check_with_python_reader(path)
    return path, chunks, full


def test_in_place_on_a_symlink_repairs_the_target_and_keeps_the_link(real_log, tmp_path,
                                                                     capsys):
    """--in-place renamed the repaired file onto the link: the link became a regular file and
    the log it pointed to stayed unrepaired."""
    path, chunks, full = real_log
    store, links = tmp_path / "store", tmp_path / "links"
    store.mkdir()
    links.mkdir()
    target = store / "run.mcap"
    target.write_bytes(path.read_bytes()[:chunks[3].chunk_start_offset + 500])  # killed
    os.chmod(target, 0o640)
    link = links / "latest.mcap"
    link.symlink_to(os.path.relpath(target, links))
    code, line, err = _repair_cli([str(link), "--in-place"], capsys)
    assert code == 0, err
    assert link.is_symlink() and link.resolve() == target.resolve()
    assert sorted(p.name for p in links.iterdir()) == ["latest.mcap"]
    assert sorted(p.name for p in store.iterdir()) == ["run.mcap"]
    assert (target.stat().st_mode & 0o777) == 0o640
    py = mcap_check.check_all(target)
    assert py.metadata["repair"]["source_complete"] == "false"
    assert py.message_count > 0
    # --out through a link (with --force) writes the file it points to, too.
    out_target = store / "fixed.mcap"
    out_target.write_bytes(b"old")
    out_link = links / "fixed.mcap"
    out_link.symlink_to(out_target)
    code, line, err = _repair_cli([str(path), "--out", str(out_link), "--force"], capsys)
    assert code == 0, err
    assert out_link.is_symlink()
    assert mcap_check.check_with_python_reader(out_target).message_count == full.message_count
