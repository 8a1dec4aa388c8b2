"""``formation repair LOG.mcap``: turn a truncated or damaged log into an indexed MCAP file.

A writer killed mid-flight leaves a data section that ends inside a record and no summary
(indexes, statistics): indexed readers such as Foxglove's refuse or mis-read it. This command
walks the data section record by record and copies every intact record (schemas, channels,
messages of every chunk whose CRC checks, metadata, attachments) into a new file with a fresh
summary section, then salvages the whole records of the chunk the writer was filling or
finishing when it died. The input is never modified unless ``--in-place`` is given.

Damage (a bad copy, a flaky card) is skipped, not taken as the end: a chunk whose
decompression or CRC fails but whose header agrees with its record length is skipped by that
length. A record whose length cannot be right (it runs past the file, disagrees with the
chunk's own header, or the opcode is none MCAP defines) is skipped by scanning forward for the
next chunk record that decompresses and whose CRC checks; a damaged stretch with no such chunk
after it ends the recovery there (what comes after it, the metadata written at close included,
is lost). The output line and the ``repair`` metadata record say how many stretches and
messages were skipped and which log time they held.
"""

from __future__ import annotations

import argparse
import os
import shutil
import struct
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from formation.errors import EXIT_OK, ConfigError, LogWriterError

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class Skipped:
    """One damaged stretch of the input that the repair skipped."""

    start_offset: int
    end_offset: int  # where reading went on (the file size if it stopped there)
    what: str
    messages: int | None = None  # from the chunk's MessageIndex records, when they follow it
    first_ns: int | None = None  # the chunk's own message time range (index, else header);
    last_ns: int | None = None   # not CRC-checked, so used only if it fits between neighbours
    before_ns: int | None = None  # last message recovered before the stretch
    after_ns: int | None = None   # first message recovered after it

    def lost_range_ns(self) -> tuple[int | None, int | None, bool]:
        """(from, to, exact): the log time lost; not exact = between the recovered neighbours
        (either may be None: nothing recovered on that side)."""
        lo, hi = self.first_ns, self.last_ns
        if (lo is not None and hi is not None and lo <= hi
                and (self.before_ns is None or lo >= self.before_ns)
                and (self.after_ns is None or hi <= self.after_ns)):
            return lo, hi, True
        return self.before_ns, self.after_ns, False


@dataclass
class RepairReport:
    path_in: Path
    path_out: Path
    bytes_in: int
    complete: bool  # the input had a DataEnd: nothing was cut off (damage may still be skipped)
    stop_reason: str  # why reading stopped ("data end" for a complete file)
    messages: int = 0
    channels: int = 0
    schemas: int = 0
    metadata: int = 0
    attachments: int = 0
    salvaged_messages: int = 0  # of ``messages``, those from the unfinished last chunk
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None
    messages_per_topic: dict[str, int] = field(default_factory=dict)
    skipped: list[Skipped] = field(default_factory=list)
    # Messages of intact chunks on a channel defined only in a skipped stretch (and not in a
    # readable summary): their encoding and schema are unknown, so they cannot be copied.
    orphan_messages: int = 0
    source_message_count: int | None = None  # from the input's summary, when it checks
    lengths_from_index: int = 0  # chunks whose damaged length the summary's index gave back

    def messages_lost(self) -> tuple[int, bool]:
        """(count, exact) of the messages in skipped stretches and on lost channels; not exact:
        a lower bound (a stretch without a readable message index)."""
        if self.source_message_count is not None:  # a closed input whose summary checks
            return max(0, self.source_message_count - self.messages), True
        known = sum(s.messages or 0 for s in self.skipped) + self.orphan_messages
        return known, all(s.messages is not None for s in self.skipped)

    def lost_ranges_s(self) -> list[str]:
        """Each skipped stretch's lost log time, in seconds from the first message."""
        starts = [t for t in [self.first_log_time_ns] + [s.lost_range_ns()[0] for s in
                                                         self.skipped] if t is not None]
        t0 = min(starts) if starts else 0
        out = []
        for s in self.skipped:
            lo, hi, exact = s.lost_range_ns()
            if exact:
                out.append(f"{(lo - t0) / 1e9:.2f}-{(hi - t0) / 1e9:.2f} s")
            elif lo is not None and hi is not None:
                out.append(f"between {(lo - t0) / 1e9:.2f} and {(hi - t0) / 1e9:.2f} s")
            elif lo is not None:
                out.append(f"after {(lo - t0) / 1e9:.2f} s")
            elif hi is not None:
                out.append(f"before {(hi - t0) / 1e9:.2f} s")
            else:
                out.append("unknown")
        return out

    def damage_text(self) -> str:
        if not self.skipped and not self.orphan_messages:
            return ""
        n, exact = self.messages_lost()
        # A stretch found again by scanning has no message index of its own to count.
        count = f"{n}" if exact else f"at least {n}" if n else "an unknown number of"
        parts = []
        if self.skipped:
            kinds = sorted({s.what for s in self.skipped})
            parts.append(f"skipped {len(self.skipped)} damaged "
                         f"{'stretch' if len(self.skipped) == 1 else 'stretches'} "
                         f"({'; '.join(kinds)})")
        text = ", ".join(parts) + (": " if parts else "") + f"{count} messages lost"
        if self.orphan_messages:
            text += (f" ({self.orphan_messages} on channels whose definition or schema was only "
                     "in damaged chunks)")
        if self.skipped:
            text += f", log time {', '.join(self.lost_ranges_s())}"
        return text

    def one_line(self) -> str:
        span = ""
        if self.first_log_time_ns is not None and self.last_log_time_ns is not None:
            span = f", {(self.last_log_time_ns - self.first_log_time_ns) / 1e9:.2f} s of log time"
        if self.complete:
            state = "complete input, rewritten"
        elif self.stop_reason.startswith("damaged"):
            state = f"recovery stopped ({self.stop_reason})"
        else:
            state = (f"truncated input ({self.stop_reason}; {self.salvaged_messages} messages "
                     "from the unfinished chunk)")
        damage = self.damage_text()
        return (f"{self.path_out}: {self.messages} messages on {self.channels} channels{span}, "
                f"{self.metadata} metadata, {self.attachments} attachments; {state}"
                + (f"; {damage}" if damage else ""))


def default_output(path_in: Path) -> Path:
    return path_in.with_name(path_in.stem + ".repaired.mcap")


def check_input(path_in: Path) -> None:
    """Refuse, before anything is written, an input from which nothing can be recovered."""
    from mcap.opcode import Opcode

    check_readable_log(path_in)
    with open(path_in, "rb") as f:
        magic = f.read(len(MCAP_MAGIC))
        head = f.read(9)
        # A run killed before its log writer wrote anything leaves an empty file (the process
        # writer's parent creates it): say so rather than call it something else than MCAP.
        if not magic:
            raise ConfigError("empty file: nothing to recover", source=str(path_in))
        if len(magic) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(magic):
            raise ConfigError(f"cut inside the MCAP magic ({len(magic)} bytes): nothing to "
                              "recover", source=str(path_in))
        if magic != MCAP_MAGIC:
            raise ConfigError("not an MCAP file (bad magic bytes)", source=str(path_in))
        # The Header comes first; a file cut inside it holds nothing to copy.
        complete = False
        if len(head) == 9:
            opcode, length = struct.unpack("<BQ", head)
            if opcode != Opcode.HEADER:
                raise ConfigError(f"first record is not a Header (opcode {opcode:#04x})",
                                  source=str(path_in))
            complete = len(f.read(length)) == length
    if not complete:
        raise ConfigError(f"cut inside the MCAP header ({path_in.stat().st_size} bytes): "
                          "nothing to recover", source=str(path_in))


def check_readable_log(path_in: Path) -> None:
    """A log that is not there, not a regular file (a pipe: "no such file" was the wrong
    reason) or that this user may not read (a PermissionError traceback): bad input."""
    try:
        if str(path_in) == "" or path_in.is_dir():
            raise ConfigError("is a directory, not a log", source=str(path_in))
        if not path_in.exists():
            raise ConfigError("no such file", source=str(path_in))
        if not path_in.is_file():
            raise ConfigError("is not a regular file (a device or a pipe), not a log",
                              source=str(path_in))
        with open(path_in, "rb"):
            pass
    except OSError as exc:  # a folder on the way this user may not enter, too
        raise ConfigError(f"cannot read: {exc.strerror or exc}", source=str(path_in)) from None


def check_output(path_out: Path) -> None:
    from formation.outputs import check_output_file

    if path_out.is_dir():
        raise ConfigError("output is a directory", source=str(path_out))
    if not path_out.parent.is_dir():
        problem = "is not a directory" if path_out.parent.exists() else "does not exist"
        raise ConfigError(f"output directory {path_out.parent} {problem}", source=str(path_out))
    # a device or a pipe (as root, --out /dev/null made /dev/null a regular file)
    check_output_file(path_out, "--out")


def repair(path_in: Path | str, path_out: Path | str, *, in_place: bool = False
           ) -> RepairReport:
    """Copy every complete record of ``path_in`` into an indexed MCAP file at ``path_out``
    (which may be ``path_in`` itself only with ``in_place``).

    Complete chunks are kept only if their CRC checks; damaged ones are skipped (see the
    module docstring). The chunk the writer was filling when it died (foxglove-sdk streams it
    to disk with placeholder lengths) is then salvaged too: its compressed prefix is
    decompressed as far as it goes and every whole record in it is kept, up to the first
    message that cannot be what was written (no CRC exists for it yet, and flipped bits
    decompress to garbage without an error: see ``implausible`` in :func:`_copy`).

    The file is built next to ``path_out`` and renamed onto it when complete, so a failure
    leaves neither a half-written file nor a damaged previous one at ``path_out``. A
    ``path_out`` that is a symbolic link (``--in-place`` on a linked log, say) is written
    through: the file it points to is replaced and the link stays, as ``cp`` would do.
    """
    path_in, path_out = Path(path_in), Path(path_out)
    check_input(path_in)
    # Renaming onto the link itself would replace it by a regular file and leave the log it
    # points to unrepaired.
    target = Path(os.path.realpath(path_out)) if path_out.is_symlink() else path_out
    check_output(target)
    if (not in_place and path_out.exists()
            and path_out.resolve() == path_in.resolve()):
        raise ConfigError("output would overwrite the input", source=str(path_in))
    # A private directory rather than mkstemp: the file in it gets the user's usual mode
    # (mkstemp's is 0600), and the rename within one file system is atomic.
    try:
        tmp_dir = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".repair",
                                        dir=target.parent))
    except OSError as exc:
        raise ConfigError(f"cannot write in {target.parent}: {exc.strerror}",
                          source=str(path_out)) from exc
    try:
        tmp = tmp_dir / target.name
        try:
            report = _copy(path_in, tmp)
        except RuntimeError as exc:
            if "FoxgloveError" not in str(exc):   # the SDK's writer; anything else is a bug
                raise
            from formation.log import write_failure

            raise LogWriterError(f"{path_out}: cannot write the repaired log: "
                                 f"{write_failure(exc, target)}") from None
        if in_place:
            shutil.copymode(path_in, tmp)
        os.replace(tmp, target)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    report.path_out = path_out
    return report


def _copy(path_in: Path, path_out: Path) -> RepairReport:
    import mmap

    import foxglove
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions
    from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema

    report = RepairReport(path_in, path_out, path_in.stat().st_size, complete=False,
                          stop_reason="")
    schemas: dict[int, Schema] = {}
    channels: dict[int, object] = {}  # input channel id -> SDK channel
    topics: dict[int, str] = {}
    protobuf_schemas: dict[int, Schema] = {}  # input channel id -> its protobuf schema
    parsers: dict[int, Any] = {}    # input channel id -> that schema's parser, once needed
    last_time_ns: dict[int, int] = {}  # input channel id -> its last copied message's log time
    salvage_refused = False
    library = ""
    awaiting_next: list[Skipped] = []  # skipped stretches whose next recovered message is due

    # The same writer as FlightLog (foxglove-sdk): mcap's Python Writer emits a SummaryOffset for
    # an empty attachment-index group, which `pymcap-cli doctor` rightly reports as an error.
    # The SDK writes publish_time = log_time (true of every FlightLog file anyway) and its own
    # sequence numbers.
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(str(path_out), allow_overwrite=True, context=ctx,
                                writer_options=MCAPWriteOptions(
                                    compression=MCAPCompression.Zstd, compression_threads=0))

    def add_channel(record: Channel, schema_of: dict[int, Schema]) -> bool:
        schema = None
        if record.schema_id:
            s = schema_of.get(record.schema_id)
            if s is None:
                return False
            schema = foxglove.Schema(name=s.name, encoding=s.encoding, data=bytes(s.data))
        channels[record.id] = ctx._create_channel(
            record.topic, message_encoding=record.message_encoding, schema=schema,
            metadata=dict(record.metadata) or None)
        topics[record.id] = record.topic
        if record.message_encoding == "protobuf" and schema is not None:
            protobuf_schemas[record.id] = schema_of[record.schema_id]
        return True

    def implausible(record: object) -> str | None:
        """Why a message of the unfinished chunk cannot be what was written, or None. No CRC
        covers that chunk yet, and a flipped bit in its compressed bytes decompresses to
        garbage without an error: messages out of order, on no channel, or not protobuf."""
        if not isinstance(record, Message):
            return None
        cid = record.channel_id
        if cid not in channels and cid not in summary.channels:
            return f"a message on channel {cid}, which no record defines"
        if record.log_time < last_time_ns.get(cid, -1):
            return f"a message on {topics.get(cid, cid)} earlier than the one before it"
        if cid not in parsers and cid in protobuf_schemas:   # only a salvage needs one
            parsers[cid] = _protobuf_parser(protobuf_schemas[cid])
        parse = parsers.get(cid)
        if parse is not None:
            try:
                parse(bytes(record.data))
            except Exception:  # noqa: BLE001 - protobuf's DecodeError, or its C parser's
                return f"a message on {topics.get(cid, cid)} that does not decode"
        return None

    def copy(record: object) -> None:
        nonlocal library
        if isinstance(record, Message):
            ch = channels.get(record.channel_id)
            if ch is None:
                # Its Channel record was in a skipped chunk: the input's summary repeats every
                # channel (and schema) when the file was closed and that summary checks.
                fallback = summary.channels.get(record.channel_id)
                if fallback is None or not add_channel(fallback, {**summary.schemas, **schemas}):
                    report.orphan_messages += 1
                    return
                ch = channels[record.channel_id]
            ch.log(record.data, record.log_time)
            last_time_ns[record.channel_id] = record.log_time
            report.messages += 1
            topic = topics[record.channel_id]
            report.messages_per_topic[topic] = report.messages_per_topic.get(topic, 0) + 1
            t = record.log_time
            if report.first_log_time_ns is None or t < report.first_log_time_ns:
                report.first_log_time_ns = t
            if report.last_log_time_ns is None or t > report.last_log_time_ns:
                report.last_log_time_ns = t
            for s in awaiting_next:
                s.after_ns = t
            awaiting_next.clear()
        elif isinstance(record, Schema):
            schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            if record.id not in channels and not add_channel(record, {**summary.schemas,
                                                                      **schemas}):
                raise _Damage(f"channel {record.topic} has unknown schema {record.schema_id}")
        elif isinstance(record, Metadata):
            writer.write_metadata(record.name, dict(record.metadata))
            report.metadata += 1
        elif isinstance(record, Attachment):
            writer.attach(log_time=record.log_time, create_time=record.create_time,
                          name=record.name, media_type=record.media_type,
                          data=bytes(record.data))
            report.attachments += 1
        elif isinstance(record, Header):
            library = record.library

    def skip(s: Skipped) -> None:
        s.before_ns = report.last_log_time_ns
        report.skipped.append(s)
        awaiting_next.append(s)

    try:
        with open(path_in, "rb") as fin, \
                mmap.mmap(fin.fileno(), 0, access=mmap.ACCESS_READ) as data:
            summary = _read_summary(data)
            report.source_message_count = summary.message_count
            for item in _walk(data, report, summary):
                if isinstance(item, Skipped):
                    skip(item)
                    continue
                record, salvaged = item
                if salvaged:
                    if salvage_refused:
                        continue
                    why = implausible(record)
                    if why is not None:
                        # what follows in the chunk comes out of the same damaged stream
                        salvage_refused = True
                        report.stop_reason += (f"; unfinished chunk damaged ({why}): the rest "
                                               "of it dropped")
                        continue
                before = report.messages
                try:
                    copy(record)
                except _Damage:
                    pass  # a lone channel record naming a schema that was lost: its messages
                    # are counted as orphans
                if salvaged:
                    report.salvaged_messages += report.messages - before
        lost, exact = report.messages_lost()
        writer.write_metadata("repair", {
            "source": path_in.name,
            "source_library": library,
            "source_bytes": str(report.bytes_in),
            "source_complete": str(report.complete).lower(),
            "stop_reason": report.stop_reason,
            "messages_recovered": str(report.messages),
            "messages_from_unfinished_chunk": str(report.salvaged_messages),
            "damaged_stretches_skipped": str(len(report.skipped)),
            "chunk_lengths_from_index": str(report.lengths_from_index),
            "messages_lost": f"{lost}" if exact else f">={lost}",
            "skipped": "; ".join(
                f"bytes {s.start_offset}-{s.end_offset} {s.what}: log time ns "
                f"{'..'.join('?' if t is None else str(t) for t in s.lost_range_ns()[:2])}"
                f"{'' if s.lost_range_ns()[2] else ' (between recovered neighbours)'}"
                for s in report.skipped),
        })
    finally:
        writer.close()
    report.channels = len(channels)
    report.schemas = len(schemas)
    return report


class _Damage(ValueError):
    """A record or chunk that cannot be what it claims to be."""


_PLACEHOLDER = 0xFFFF_FFFF_FFFF_FFFF  # what a streaming writer puts in a length it will patch
_CHUNK_FIXED = struct.calcsize("<QQQI")  # start time, end time, uncompressed size, CRC
_MAX_CHUNK_BYTES = 1 << 32  # an uncompressed size beyond this is a damaged header, not a chunk
_CUT_REASONS = {
    "filling": "unfinished chunk at the end (writer stopped while filling it)",
    "finishing": "unfinished chunk at the end (writer stopped while finishing it)",
    "cut": "last chunk cut short (the file ends inside it)",
}


@dataclass
class _Summary:
    """What a closed input's summary section repeats, if its CRC checks."""

    schemas: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)
    message_count: int | None = None
    chunk_lengths: dict = field(default_factory=dict)  # chunk record offset -> its length


def _read_summary(data) -> _Summary:
    from mcap.opcode import Opcode
    from mcap.records import Channel, ChunkIndex, Schema, Statistics

    out = _Summary()
    size = len(data)
    footer = size - len(MCAP_MAGIC) - 29
    if footer < len(MCAP_MAGIC) or data[size - len(MCAP_MAGIC):] != MCAP_MAGIC:
        return out
    opcode, length, start, _, crc = struct.unpack_from("<BQQQI", data, footer)
    if opcode != Opcode.FOOTER or length != 20 or not len(MCAP_MAGIC) < start <= footer:
        return out
    if crc == 0 or zlib.crc32(data[start:footer + 25]) != crc:
        return out  # an unchecked summary could name channels wrongly: not worth the risk
    readers = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
               Opcode.STATISTICS: Statistics.read, Opcode.CHUNK_INDEX: ChunkIndex.read}
    pos = start
    try:
        while pos + 9 <= footer:
            opcode, length = struct.unpack_from("<BQ", data, pos)
            body = data[pos + 9:pos + 9 + length]
            if opcode in readers:
                record = _parse(readers[opcode], body)
                if isinstance(record, Schema):
                    out.schemas[record.id] = record
                elif isinstance(record, Channel):
                    out.channels[record.id] = record
                elif isinstance(record, ChunkIndex):
                    out.chunk_lengths[record.chunk_start_offset] = record.chunk_length
                else:
                    out.message_count = record.message_count
            pos += 9 + length
    except _Damage:
        return _Summary()
    return out


def _parse(read, body: bytes, *, with_length: bool = False):
    """One record from its whole body, which it must use up exactly."""
    import io

    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError

    stream = ReadDataStream(io.BytesIO(body))
    try:
        record = read(stream, len(body)) if with_length else read(stream)
    except (McapError, struct.error, UnicodeDecodeError, ValueError, OverflowError,
            MemoryError) as exc:
        raise _Damage(f"{type(exc).__name__}: {exc}") from exc
    if stream.count != len(body):
        raise _Damage(f"record of {len(body)} bytes holds {stream.count}")
    return record


def _chunk_records(data, start: int, length: int, *, need_crc: bool) -> list:
    """The records of the whole Chunk record body ``data[start:start + length]``, all
    checked, or _Damage. The header must agree with the record's length (else
    _Damage("inconsistent ...")): only then is that length to be trusted to find the next
    record. The body is copied only once its header agrees (the resync tries many)."""
    from mcap.opcode import Opcode
    from mcap.records import Channel, Message, Schema

    if length < _CHUNK_FIXED + 4:
        raise _Damage("inconsistent chunk header (too short)")
    _, _, usize, crc, clen = struct.unpack_from("<QQQII", data, start)
    head = _CHUNK_FIXED + 4 + clen + 8
    if clen > 16 or length < head:
        raise _Damage("inconsistent chunk header (compression name)")
    compression = data[start + _CHUNK_FIXED + 4:start + _CHUNK_FIXED + 4 + clen]
    (records_len,) = struct.unpack_from("<Q", data, start + head - 8)
    if (compression not in (b"zstd", b"lz4", b"") or records_len != length - head
            or usize > _MAX_CHUNK_BYTES):
        raise _Damage("inconsistent chunk header")
    if need_crc and crc == 0:
        raise _Damage("no CRC")
    compressed = data[start + head:start + length]
    try:
        if compression == b"zstd":
            import zstandard

            raw = zstandard.ZstdDecompressor().decompress(compressed, max_output_size=usize)
        elif compression == b"lz4":
            import lz4.frame

            raw = lz4.frame.decompress(compressed)
        else:
            raw = bytes(compressed)
    except Exception as exc:  # noqa: BLE001 - zstd and lz4 raise their own error types
        raise _Damage(f"does not decompress ({type(exc).__name__})") from exc
    if len(raw) != usize:
        raise _Damage("decompressed size differs from its header")
    if crc and zlib.crc32(raw) != crc:
        raise _Damage("CRC mismatch")
    readers = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read}
    records, pos = [], 0
    while pos < len(raw):
        if pos + 9 > len(raw):
            raise _Damage("records do not fill the chunk")
        opcode, rlen = struct.unpack_from("<BQ", raw, pos)
        if pos + 9 + rlen > len(raw):
            raise _Damage("a record runs past the chunk")
        rbody = raw[pos + 9:pos + 9 + rlen]
        if opcode == Opcode.MESSAGE:
            records.append(_parse(Message.read, rbody, with_length=True))
        elif opcode in readers:
            records.append(_parse(readers[opcode], rbody))
        pos += 9 + rlen
    return records


def _next_chunk(data, start: int) -> int | None:
    """Offset of the first chunk record at or after ``start`` that is whole, decompresses and
    whose CRC checks: where reading can go on after bytes whose record length is garbage."""
    from mcap.opcode import Opcode

    size = len(data)
    pos = start
    while True:
        pos = data.find(bytes([Opcode.CHUNK]), pos)
        if pos < 0 or pos + 9 > size:
            return None
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if pos + 9 + length <= size:
            try:
                _chunk_records(data, pos + 9, length, need_crc=True)
                return pos
            except _Damage:
                pass
        pos += 1


def _message_index(body) -> tuple[int, int | None, int | None]:
    """(entries, first, last log time) of one MessageIndex record body, or _Damage."""
    if len(body) < 6:
        raise _Damage("short message index")
    (n_bytes,) = struct.unpack_from("<I", body, 2)
    if n_bytes != len(body) - 6 or n_bytes % 16:
        raise _Damage("inconsistent message index")
    times = [struct.unpack_from("<Q", body, 6 + 16 * i)[0] for i in range(n_bytes // 16)]
    return len(times), min(times, default=None), max(times, default=None)


def _walk(data, report: RepairReport, summary: _Summary):
    """Yield (record, from_unfinished_chunk) for every intact record of the data section, in
    file order, and a Skipped for every damaged stretch; set ``report``'s stop_reason and
    complete."""
    from mcap.opcode import Opcode
    from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema

    size = len(data)
    readers = {Opcode.HEADER: Header.read, Opcode.SCHEMA: Schema.read,
               Opcode.CHANNEL: Channel.read, Opcode.METADATA: Metadata.read}
    offset = len(MCAP_MAGIC)
    indexed: Skipped | None = None  # a skipped chunk whose MessageIndex records follow it
    # A file that ends in a Footer and the magic was closed: a record running past its end is
    # damage (a garbage length), not the cut of a killed writer, and there is no unfinished
    # chunk to salvage.
    closed = (size >= 2 * len(MCAP_MAGIC) + 29 and data[size - 8:] == MCAP_MAGIC
              and struct.unpack_from("<BQ", data, size - 37) == (Opcode.FOOTER, 20))

    def resync(what: str):
        """Skip garbage at ``offset`` to the next intact chunk: the new offset, or None."""
        nxt = _next_chunk(data, offset + 1)
        report_skip = Skipped(offset, size if nxt is None else nxt, what)
        if nxt is None:
            report.stop_reason = f"damaged: {what} at byte {offset}, no intact chunk after it"
        return nxt, report_skip

    while True:
        if offset + 9 > size:
            report.stop_reason = ("file ends between records" if offset == size
                                  else "cut inside a record's opcode and length")
            return
        opcode, length = struct.unpack_from("<BQ", data, offset)
        indexed_length = summary.chunk_lengths.get(offset)
        if (indexed_length is not None and 9 <= indexed_length <= size - offset
                and (opcode, length) != (Opcode.CHUNK, indexed_length - 9)):
            # A closed file's (CRC-checked) chunk index says where this chunk ends: its own
            # opcode or length is what was damaged, and the chunk's CRC still checks the rest.
            opcode, length = Opcode.CHUNK, indexed_length - 9
            report.lengths_from_index += 1
        end = offset + 9 + length
        if opcode in (Opcode.DATA_END, Opcode.FOOTER):
            # After DataEnd comes the summary (indexes, statistics): the writer rebuilds it.
            report.complete = True
            report.stop_reason = "data end"
            return
        known = Opcode.HEADER <= opcode <= Opcode.DATA_END or opcode >= 0x80
        if not known or end > size:
            what = (f"unknown opcode {opcode:#04x}" if not known
                    else "record length past the end of the file")
            nxt, skipped = resync(what)
            if nxt is not None:
                yield skipped
                offset, indexed = nxt, None
                continue
            if known and opcode == Opcode.CHUNK and not closed:
                # The writer died while filling this chunk (placeholder length) or the file
                # was cut inside it: what decompresses of it is the last of the flight.
                report.stop_reason = _CUT_REASONS["filling" if length == _PLACEHOLDER
                                                  else "cut"]
                yield from _salvage(data[offset + 9:], report)
                return
            if known and not closed:  # the file ends inside it: a killed writer's cut
                report.stop_reason = f"cut inside a record (opcode {opcode:#04x})"
                return
            yield skipped
            return
        if opcode == Opcode.CHUNK:
            try:
                records = _chunk_records(data, offset + 9, length, need_crc=False)
            except _Damage as exc:
                body = data[offset + 9:end]
                if end == size and _header_unfinished(body):
                    # The writer ends a chunk by patching its length, then (a second write)
                    # the header's sizes; killed between the two, every compressed byte of
                    # the chunk is on disk, and only this salvage can read them.
                    report.stop_reason = _CUT_REASONS["finishing"]
                    yield from _salvage(body, report)
                    return
                if str(exc).startswith("inconsistent"):
                    nxt, skipped = resync(f"chunk with an {exc}")
                    yield skipped
                    if nxt is None:
                        return
                    offset, indexed = nxt, None
                    continue
                start_ns, end_ns = struct.unpack_from("<QQ", body, 0)
                indexed = Skipped(offset, end, f"chunk: {exc}", first_ns=start_ns,
                                  last_ns=end_ns)
                yield indexed
                offset = end
                continue
            for record in records:
                yield record, False
            indexed = None
            offset = end
            continue
        body = data[offset + 9:end]
        if opcode == Opcode.MESSAGE_INDEX:
            if indexed is not None:  # the index of a skipped chunk: what it held
                try:
                    n, lo, hi = _message_index(body)
                except _Damage:
                    pass
                else:
                    indexed.messages = (indexed.messages or 0) + n
                    if lo is not None:
                        if indexed.messages == n:  # the first index: drop the header's times
                            indexed.first_ns, indexed.last_ns = lo, hi
                        else:
                            indexed.first_ns = min(indexed.first_ns, lo)
                            indexed.last_ns = max(indexed.last_ns, hi)
        elif opcode in readers or opcode in (Opcode.MESSAGE, Opcode.ATTACHMENT):
            indexed = None
            try:
                if opcode == Opcode.MESSAGE:
                    record = _parse(Message.read, body, with_length=True)
                elif opcode == Opcode.ATTACHMENT:
                    (crc,) = struct.unpack_from("<I", body, len(body) - 4) if len(body) >= 4 \
                        else (0,)
                    if crc and zlib.crc32(body[:-4]) != crc:
                        raise _Damage("CRC mismatch")
                    record = _parse(Attachment.read, body)
                else:
                    record = _parse(readers[opcode], body)
            except _Damage as exc:
                yield Skipped(offset, end, f"{Opcode(opcode).name.lower()} record: {exc}",
                              messages=int(opcode == Opcode.MESSAGE))
            else:
                yield record, False
        else:
            indexed = None  # summary-type or private records in the data section: not data
        offset = end


def _protobuf_parser(schema) -> Any:
    """``FromString`` of a protobuf schema's message class, or a parser that accepts
    anything when the schema is not a protobuf FileDescriptorSet naming its type."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from google.protobuf.message import DecodeError

    try:
        files = descriptor_pb2.FileDescriptorSet.FromString(bytes(schema.data))
        pool = descriptor_pool.DescriptorPool()
        for file in files.file:
            pool.Add(file)
        message_type = pool.FindMessageTypeByName(schema.name)
    except (DecodeError, KeyError, TypeError, ValueError):  # a schema this check cannot use
        return lambda data: None
    return message_factory.GetMessageClass(message_type).FromString


def _salvage(chunk_body, report: RepairReport):
    """(record, True) for the whole records of the trailing chunk that does not fit in the
    file: one whose length was never written (the writer died while filling it), one cut
    short, or one whose header was not finished (see :func:`repair`)."""
    try:
        for record in _unfinished_chunk_records(bytes(chunk_body)):
            yield record, True
    except Exception as exc:  # noqa: BLE001 - best effort: zstd/lz4/record errors
        # all just end the salvage; what was decoded before stays.
        report.stop_reason += f"; unfinished chunk: {type(exc).__name__}: {exc}"


def _unfinished_chunk_records(header: bytes):
    """Records of an unfinished chunk's body (from its header on, as far as the file goes)."""
    import io

    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Channel, Message, Schema

    # Chunk: message_start_time, message_end_time, uncompressed_size, uncompressed_crc,
    # compression (string), records (u64 length + bytes).
    fixed = _CHUNK_FIXED
    if len(header) < fixed + 4:
        return
    (clen,) = struct.unpack_from("<I", header, fixed)
    compression = header[fixed + 4:fixed + 4 + clen].decode()
    data = header[fixed + 4 + clen + 8:]
    if compression == "zstd":
        import zstandard

        raw = zstandard.ZstdDecompressor().decompressobj().decompress(data)
    elif compression == "lz4":
        import lz4.frame

        raw = lz4.frame.LZ4FrameDecompressor().decompress(data)
    elif compression == "":
        raw = data
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    pos = 0
    readers = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read}
    while pos + 9 <= len(raw):
        opcode, length = struct.unpack_from("<BQ", raw, pos)
        if pos + 9 + length > len(raw):
            break  # the record being written when the process died
        body = ReadDataStream(io.BytesIO(raw[pos + 9:pos + 9 + length]))
        if opcode == Opcode.MESSAGE:
            yield Message.read(body, length)
        elif opcode in readers:
            yield readers[opcode](body)
        pos += 9 + length


def _header_unfinished(body) -> bool:
    """Whether a whole Chunk record's body still has the placeholder records length the
    writer puts there first (mcap's reader cannot skip such a chunk: it would read 2^64
    bytes)."""
    fixed = _CHUNK_FIXED
    if len(body) < fixed + 4:
        return True
    (clen,) = struct.unpack_from("<I", body, fixed)
    end = fixed + 4 + clen
    if len(body) < end + 8:
        return True
    (records_len,) = struct.unpack_from("<Q", body, end)
    return records_len > len(body) - end - 8


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, help="MCAP file of a killed or crashed run")
    parser.add_argument("--out", type=Path, default=None,
                        help="repaired file (default: LOG.repaired.mcap next to LOG)")
    parser.add_argument("--in-place", action="store_true",
                        help="replace LOG by the repaired file (atomically)")
    parser.add_argument("--force", action="store_true", help="overwrite --out if it exists")


def execute(args: argparse.Namespace) -> int:
    path_in: Path = args.log
    if args.in_place and args.out is not None:
        raise ConfigError("--in-place and --out exclude each other")
    if args.in_place:
        report = repair(path_in, path_in, in_place=True)
    else:
        check_input(path_in)  # a missing input is the error to report, not the output
        out = args.out if args.out is not None else default_output(path_in)
        check_output(out)
        if out.exists() and not args.force:
            raise ConfigError("output exists (use --force to overwrite)", source=str(out))
        report = repair(path_in, out)
    print(report.one_line())
    return EXIT_OK
