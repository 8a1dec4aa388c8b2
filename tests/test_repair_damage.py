"""formation repair on real simulator logs with damaged bytes: a damaged chunk is skipped, the
intact chunks after it are kept, and the line says what was lost; --in-place on a symlink."""

from __future__ import annotations

import io
import os
import sys
from pathlib import Path

import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from formation import plot
from formation import repair as repair_cmd
from formation.errors import ConfigError, FormationError

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mcap_check  # noqa: E402
from conftest import SCENARIOS, drawn_figures  # noqa: E402


def _repair_damaged(bad: bytes, tmp_path: Path, capsys):
    """``bad`` written as bad.mcap and repaired to fixed.mcap: (src, out, _repair_cli's)."""
    src, out = tmp_path / "bad.mcap", tmp_path / "fixed.mcap"
    src.write_bytes(bytes(bad))
    return src, out, _repair_cli([str(src), "--out", str(out)], capsys)


def _zeroed(data: bytes, chunk) -> bytearray:
    """``data`` with 64 zero bytes in the middle of ``chunk`` (a bad copy): zstd fails."""
    bad = bytearray(data)
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    bad[middle:middle + 64] = bytes(64)
    return bad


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


def _chunk_keys(data: bytes, chunk, *, defined: set | None = None
                ) -> tuple[list[tuple[str, int]], int]:
    """(topic, log time) of every message in ``chunk``, read with mcap's own StreamReader
    from the intact file, and the message count; ``defined`` gets the ("channel", id) and
    ("schema", id) of the channels and schemas the chunk defines."""
    raw = data[chunk.chunk_start_offset:chunk.chunk_start_offset + chunk.chunk_length]
    topics, keys = {}, []
    whole = StreamReader(io.BytesIO(data), validate_crcs=True)
    for record in whole.records:
        if isinstance(record, Channel):
            topics[record.id] = record.topic
    records = StreamReader(io.BytesIO(raw), skip_magic=True, validate_crcs=True).records
    try:
        for record in records:
            if isinstance(record, (Channel, Schema)) and defined is not None:
                defined.add(("channel" if isinstance(record, Channel) else "schema", record.id))
            if isinstance(record, Message):
                keys.append((topics[record.channel_id], record.log_time))
    except EndOfFile:  # a lone chunk has no footer after it
        pass
    return keys, len(keys)


def _without(full, keys) -> dict:
    keys, out = set(keys), {}
    for topic, msgs in full.messages.items():
        kept = [m for m in msgs if (topic, m[0]) not in keys]
        if kept:
            out[topic] = kept
    return out


def _seconds(full, chunk) -> tuple[float, float]:
    t0 = min(m[0] for msgs in full.messages.values() for m in msgs)
    return (chunk.message_start_time - t0) / 1e9, (chunk.message_end_time - t0) / 1e9


@pytest.mark.parametrize("damage", ["zeroed", "bit"])
def test_a_damaged_chunk_in_the_middle_loses_only_that_chunk(real_log, tmp_path, capsys,
                                                             damage):
    """A log with one damaged chunk in the middle lost every later chunk: reading stopped at
    the first CRC or decompression failure. Now that chunk is skipped (by its record length),
    every other message is kept byte for byte, and the line says what was lost."""
    path, chunks, full = real_log
    data = path.read_bytes()
    victim = chunks[2]
    if damage == "zeroed":
        bad = _zeroed(data, victim)
    else:  # one flipped bit in the compressed bytes
        bad = bytearray(data)
        bad[victim.chunk_start_offset + victim.chunk_length - 200] ^= 0x10
    src, out, (code, line, err) = _repair_damaged(bad, tmp_path, capsys)
    assert code == 0, err
    py = mcap_check.check_all(out)  # @mcap/core, pymcap-cli doctor, the Python reader
    lost, n_lost = _chunk_keys(data, victim)
    assert n_lost > 100
    assert py.messages == _without(full, lost)
    assert py.message_count == full.message_count - n_lost
    # Later chunks are there: the last second of the flight too.
    assert max(m[0] for m in py.messages["/uav1/state"]) == max(
        m[0] for m in full.messages["/uav1/state"])
    lo, hi = _seconds(full, victim)
    assert "complete input" in line and "skipped 1 damaged stretch" in line, line
    assert f"{n_lost} messages lost" in line, line
    assert f"log time {lo:.2f}-{hi:.2f} s" in line, line  # what the chunk's index says
    meta = py.metadata["repair"]
    assert meta["damaged_stretches_skipped"] == "1" and meta["messages_lost"] == str(n_lost)
    assert meta["skipped"].startswith(f"bytes {victim.chunk_start_offset}-"), meta
    # The summary and run metadata written at close are kept.
    assert py.metadata["summary"] == full.metadata["summary"]
    # formation plot reads the repaired log (it refuses the damaged one).
    with pytest.raises(ConfigError, match="repair"):
        plot.read_flight(src)
    flight = plot.read_flight(out)
    times = flight.agents[1].time_s
    assert len(times) == len(full.messages["/uav1/state"]) - sum(
        1 for t, k in lost if t == "/uav1/state")
    assert max(b - a for a, b in zip(times, times[1:])) == pytest.approx(1.02)


def test_the_figures_of_a_repaired_log_break_at_the_lost_second(real_log, tmp_path, capsys):
    """The plot of a log repaired past a damaged chunk drew straight lines across the second it
    lost, as if the aircraft had flown them: every line over that second now breaks in it."""
    pytest.importorskip("matplotlib")
    import math

    import matplotlib.pyplot as plt

    path, chunks, _ = real_log
    _, out, (code, _, err) = _repair_damaged(_zeroed(path.read_bytes(), chunks[2]), tmp_path,
                                             capsys)
    assert code == 0, err
    times = plot.read_flight(out).agents[1].time_s
    i = max(range(len(times) - 1), key=lambda k: times[k + 1] - times[k])
    before, after = times[i], times[i + 1]
    assert after - before > 0.9  # the lost chunk's second
    figures = drawn_figures(out, tmp_path / "plots")
    try:
        crossing = 0
        for fig in figures:
            if "trajectories" in fig.axes[0].get_title():
                continue  # east against north: no time axis
            for ax in fig.axes:
                for line in ax.get_lines():
                    x, y = list(line.get_xdata()), list(line.get_ydata())
                    if len(x) < 3 or not (min(x) < before and max(x) > after):
                        continue  # a margin's or a reference line's two ends
                    crossing += 1
                    assert any(before < xi < after and math.isnan(yi) for xi, yi in zip(x, y)), \
                        (fig.axes[0].get_title(), ax.get_ylabel(), line.get_label())
        assert crossing >= 3 + 3 + 1, crossing  # errors, pairs, decision rows, reference, ...
    finally:
        for fig in figures:
            plt.close(fig)


def test_a_garbage_chunk_length_is_read_past(real_log, tmp_path, capsys):
    """The record length of a chunk in the middle overwritten: in a closed log the summary's
    chunk index (its CRC checked) still says where the chunk ends, and nothing is lost; in a
    killed log (no summary) reading resynchronises on the next chunk whose CRC checks, and
    only the chunk whose length was lost is skipped."""
    path, chunks, full = real_log
    data = path.read_bytes()
    victim = chunks[2]
    bad = bytearray(data)
    bad[victim.chunk_start_offset + 1:victim.chunk_start_offset + 9] = b"\x13\x37" * 4
    src, out, (code, line, err) = _repair_damaged(bad, tmp_path, capsys)
    assert code == 0, err
    assert line.endswith("complete input, rewritten"), line
    py = mcap_check.check_all(out)
    assert py.messages == full.messages
    assert py.metadata["repair"]["chunk_lengths_from_index"] == "1"
    # Killed inside the sixth chunk: no summary, no chunk index.
    killed = chunks[5].chunk_start_offset + chunks[5].chunk_length // 2
    cut, cut_out = tmp_path / "cut.mcap", tmp_path / "cut.repaired.mcap"
    cut.write_bytes(data[:killed])  # the same cut, undamaged
    code, _, err = _repair_cli([str(cut), "--out", str(cut_out)], capsys)
    assert code == 0, err
    undamaged = mcap_check.check_with_python_reader(cut_out)
    cut.write_bytes(bytes(bad[:killed]))
    cut_out.unlink()
    code, line, err = _repair_cli([str(cut), "--out", str(cut_out)], capsys)
    assert code == 0, err
    py = mcap_check.check_all(cut_out)
    lost, n_lost = _chunk_keys(data, victim)
    assert py.messages == _without(undamaged, lost)
    assert py.metadata["repair"]["messages_from_unfinished_chunk"] == \
        undamaged.metadata["repair"]["messages_from_unfinished_chunk"]
    lo, hi = _seconds(full, victim)
    assert "truncated input" in line and "skipped 1 damaged stretch (record length past the " \
        f"end of the file): an unknown number of messages lost, log time between {lo - 0.02:.2f} and " \
        f"{hi + 0.02:.2f} s" in line, line


def test_the_first_chunk_damaged_keeps_later_messages_on_its_channels(real_log, tmp_path,
                                                                       capsys):
    """The first chunk holds every channel's and schema's definition: its loss made every later
    message unreadable. A closed log's summary repeats them (its CRC checked), so the later
    chunks are kept; a killed log has no summary, and their messages are counted as lost."""
    path, chunks, full = real_log
    data = path.read_bytes()
    first = chunks[0]
    bad = bytearray(data)
    bad[first.chunk_start_offset + first.chunk_length - 100] ^= 0x01
    src, out, (code, line, err) = _repair_damaged(bad, tmp_path, capsys)
    assert code == 0, err
    py = mcap_check.check_all(out)
    in_first: set[tuple[str, int]] = set()
    lost, n_lost = _chunk_keys(data, first, defined=in_first)
    assert in_first  # the first chunk defines channels later chunks use
    assert py.messages == _without(full, lost)
    assert f"{n_lost} messages lost" in line, line
    # Killed after the fourth chunk: no summary to take the channels from.
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bytes(bad[:chunks[4].chunk_start_offset]))
    out2 = tmp_path / "cut.repaired.mcap"
    code, line, err = _repair_cli([str(cut), "--out", str(out2)], capsys)
    assert code == 0, err
    # Lost with the first chunk: its channels, and the later channels of its schemas.
    orphaned = {c.topic for c in make_reader(io.BytesIO(data)).get_summary().channels.values()
                if ("channel", c.id) in in_first or ("schema", c.schema_id) in in_first}
    later = [k for c in chunks[1:4] for k in _chunk_keys(data, c)[0]]
    orphans = sum(1 for topic, _ in later if topic in orphaned)
    assert orphans > 100
    assert f"{n_lost + orphans} messages lost ({orphans} on channels whose definition or " \
           "schema was only in damaged chunks)" in line, line
    py = mcap_check.check_all(out2)
    assert py.message_count == len(later) - orphans
    assert not orphaned & set(py.messages)


def test_garbage_length_with_no_intact_chunk_after_it_stops_there(real_log, tmp_path, capsys):
    """Damage in the length of the metadata written at close, after the last chunk: no chunk
    after it to resynchronise on, so the recovery stops there, keeps everything before, and
    says so (the summary metadata is lost with it)."""
    path, chunks, full = real_log
    data = path.read_bytes()
    with open(path, "rb") as f:
        closing = [m for m in make_reader(f).get_summary().metadata_indexes
                   if m.name == "summary"]
    assert len(closing) == 1 and closing[0].offset > chunks[-1].chunk_start_offset
    offset = closing[0].offset
    bad = bytearray(data)
    bad[offset + 1:offset + 9] = b"\xee" * 8
    src, out, (code, line, err) = _repair_damaged(bad, tmp_path, capsys)
    assert code == 0, err
    py = mcap_check.check_all(out)
    assert py.messages == full.messages
    assert "summary" not in py.metadata and "run" in py.metadata
    assert ("recovery stopped (damaged: record length past the end of the file at byte "
            f"{offset}, no intact chunk after it" in line), line
    assert "skipped 1 damaged stretch (record length past the end of the file): 0 messages " \
        "lost" in line, line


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


def test_an_undamaged_log_reports_no_damage(real_log, tmp_path, capsys):
    path, chunks, full = real_log
    out = tmp_path / "same.mcap"
    code, line, err = _repair_cli([str(path), "--out", str(out)], capsys)
    assert code == 0, err
    assert line.endswith("complete input, rewritten"), line
    py = mcap_check.check_with_python_reader(out)
    assert py.messages == full.messages
    assert py.metadata["repair"]["damaged_stretches_skipped"] == "0"
    assert py.metadata["repair"]["messages_lost"] == "0"


def test_flipped_bits_in_an_unfinished_last_chunk_never_reach_the_repaired_log(real_log,
                                                                               tmp_path):
    """The file cut inside its fourth chunk (its CRC not there to check), with one bit flipped
    in the chunk's compressed records: zstd decompressed the garbage without an error, and
    repair kept it, messages that did not decode and log times running backwards (14 of 40
    such flips). Now the salvage stops at the first message that is on no channel, earlier
    than its channel's last, or does not decode against its schema, and says so; every
    repaired file decodes in full with log times in order on each channel."""
    import random

    path, chunks, full = real_log
    data = path.read_bytes()
    chunk = chunks[3]
    cut = chunk.chunk_start_offset + int(chunk.chunk_length * 0.97)  # past its first zstd block
    rng = random.Random(4)
    stopped = 0
    for flip in range(24):
        bad = bytearray(data[:cut])
        at = rng.randrange(chunk.chunk_start_offset + 80, cut)
        bad[at] ^= 1 << rng.randrange(8)
        src, out = tmp_path / f"bad{flip}.mcap", tmp_path / f"fixed{flip}.mcap"
        src.write_bytes(bytes(bad))
        report = repair_cmd.repair(src, out)
        stopped += "unfinished chunk damaged" in report.stop_reason
        assert _decodes_in_order(out) == report.messages, flip
    assert stopped >= 4, stopped


def _decodes_in_order(path: Path) -> int:
    """How many messages ``path`` holds, each parsed against its schema by google.protobuf,
    with log times never going backwards on a channel (AssertionError otherwise). Values are
    not compared: a flipped bit inside a number still decodes, and without a CRC no reader
    can tell (mcap_check's readers would report the timestamp field that no longer equals
    the log time)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    parsers, last, count = {}, {}, 0
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if schema.id not in parsers:
                pool = descriptor_pool.DescriptorPool()
                for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(file)
                parsers[schema.id] = message_factory.GetMessageClass(
                    pool.FindMessageTypeByName(schema.name)).FromString
            parsers[schema.id](message.data)
            assert message.log_time >= last.get(channel.id, -1), channel.topic
            last[channel.id] = message.log_time
            count += 1
    return count
