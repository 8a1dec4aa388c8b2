"""``formation repair LOG.mcap``: turn a truncated log (killed run) into an indexed MCAP file.

A writer killed mid-flight leaves a data section that ends inside a record and no summary
(indexes, statistics): indexed readers such as Foxglove's refuse or mis-read it. A streaming
reader still recovers every complete record up to the cut; this command copies those
(schemas, channels, messages of every complete chunk, metadata, attachments) into a new file
with a fresh summary section, then salvages the whole records of the chunk the writer was
filling or finishing when it died. The input is never modified unless ``--in-place`` is given.
"""

from __future__ import annotations

import argparse
import os
import shutil
import struct
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from formation.errors import EXIT_OK, ConfigError

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class RepairReport:
    path_in: Path
    path_out: Path
    bytes_in: int
    complete: bool  # the input had a footer: nothing was lost, the file was just rewritten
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

    def one_line(self) -> str:
        span = ""
        if self.first_log_time_ns is not None and self.last_log_time_ns is not None:
            span = f", {(self.last_log_time_ns - self.first_log_time_ns) / 1e9:.2f} s of log time"
        if self.complete:
            state = "complete input, rewritten"
        else:
            state = (f"truncated input ({self.stop_reason}; {self.salvaged_messages} messages "
                     "from the unfinished chunk)")
        return (f"{self.path_out}: {self.messages} messages on {self.channels} channels{span}, "
                f"{self.metadata} metadata, {self.attachments} attachments; {state}")


def default_output(path_in: Path) -> Path:
    return path_in.with_name(path_in.stem + ".repaired.mcap")


def check_input(path_in: Path) -> None:
    """Refuse, before anything is written, an input from which nothing can be recovered."""
    from mcap.opcode import Opcode

    if not path_in.is_file():
        raise ConfigError("is a directory, not a log" if path_in.is_dir() else "no such file",
                          source=str(path_in))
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


def check_output(path_out: Path) -> None:
    if path_out.is_dir():
        raise ConfigError("output is a directory", source=str(path_out))
    if not path_out.parent.is_dir():
        problem = "is not a directory" if path_out.parent.exists() else "does not exist"
        raise ConfigError(f"output directory {path_out.parent} {problem}", source=str(path_out))


def repair(path_in: Path | str, path_out: Path | str, *, in_place: bool = False
           ) -> RepairReport:
    """Copy every complete record of ``path_in`` into an indexed MCAP file at ``path_out``
    (which may be ``path_in`` itself only with ``in_place``).

    Complete chunks are read with ``mcap``'s StreamReader (CRC-checked). The chunk the writer
    was filling when it died (foxglove-sdk streams it to disk with placeholder lengths) is then
    salvaged too: its compressed prefix is decompressed as far as it goes and every whole
    record in it is kept (no CRC exists for it yet; zstd/lz4 framing still rejects garbage).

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
        report = _copy(path_in, tmp)
        if in_place:
            shutil.copymode(path_in, tmp)
        os.replace(tmp, target)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    report.path_out = path_out
    return report


def _copy(path_in: Path, path_out: Path) -> RepairReport:
    import foxglove
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions
    from mcap.exceptions import McapError
    from mcap.records import Attachment, Channel, DataEnd, Footer, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from zstandard import ZstdError

    report = RepairReport(path_in, path_out, path_in.stat().st_size, complete=False,
                          stop_reason="")
    schemas: dict[int, Schema] = {}
    channels: dict[int, object] = {}  # input channel id -> SDK channel
    topics: dict[int, str] = {}
    library = ""

    # The same writer as FlightLog (foxglove-sdk): mcap's Python Writer emits a SummaryOffset for
    # an empty attachment-index group, which `pymcap-cli doctor` rightly reports as an error.
    # The SDK writes publish_time = log_time (true of every FlightLog file anyway) and its own
    # sequence numbers.
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(str(path_out), allow_overwrite=True, context=ctx,
                                writer_options=MCAPWriteOptions(
                                    compression=MCAPCompression.Zstd, compression_threads=0))

    def copy(record: object) -> bool:
        """Copy one record; False at the end of the data section."""
        nonlocal library
        if isinstance(record, Message):
            ch = channels.get(record.channel_id)
            if ch is None:
                raise ValueError(f"message on unknown channel {record.channel_id}")
            ch.log(record.data, record.log_time)
            report.messages += 1
            topic = topics[record.channel_id]
            report.messages_per_topic[topic] = report.messages_per_topic.get(topic, 0) + 1
            t = record.log_time
            if report.first_log_time_ns is None or t < report.first_log_time_ns:
                report.first_log_time_ns = t
            if report.last_log_time_ns is None or t > report.last_log_time_ns:
                report.last_log_time_ns = t
        elif isinstance(record, Schema):
            schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            if record.id not in channels:
                schema = None
                if record.schema_id:
                    s = schemas.get(record.schema_id)
                    if s is None:
                        raise ValueError(f"channel {record.topic} has unknown schema "
                                         f"{record.schema_id}")
                    schema = foxglove.Schema(name=s.name, encoding=s.encoding, data=bytes(s.data))
                channels[record.id] = ctx._create_channel(
                    record.topic, message_encoding=record.message_encoding, schema=schema,
                    metadata=dict(record.metadata) or None)
                topics[record.id] = record.topic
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
        elif isinstance(record, (DataEnd, Footer)):
            # After DataEnd comes the summary (indexes, statistics): the writer rebuilds it.
            report.complete = True
            report.stop_reason = "data end"
            return False
        return True

    try:
        with open(path_in, "rb") as fin:
            reader = StreamReader(fin, validate_crcs=True)
            try:
                for record in reader.records:
                    if not copy(record):
                        break
            except (McapError, ValueError, EOFError, OSError, OverflowError, MemoryError,
                    struct.error, ZstdError, RuntimeError) as exc:
                # The cut (or damage): everything before it has been copied. A killed writer
                # can stop at any byte; a record cut inside a fixed-size field (a MessageIndex,
                # say) leaves a short read that mcap unpacks as it is: struct.error. A chunk
                # whose length was patched but not yet its header has a placeholder records
                # length, which mcap tries to read: OverflowError. Damaged bytes inside a
                # chunk fail its decompression (ZstdError; lz4 raises RuntimeError) before its
                # CRC is checked.
                report.stop_reason = _reason(exc)
        if not report.complete:
            try:
                for record in _unfinished_chunk_records(path_in):
                    copy(record)
                    report.salvaged_messages += isinstance(record, Message)
            except Exception as exc:  # noqa: BLE001 - best effort: zstd/lz4/record errors
                # all just end the salvage; what was decoded before stays.
                report.stop_reason += f"; unfinished chunk: {type(exc).__name__}: {exc}"
        writer.write_metadata("repair", {
            "source": path_in.name,
            "source_library": library,
            "source_bytes": str(report.bytes_in),
            "source_complete": str(report.complete).lower(),
            "stop_reason": report.stop_reason,
            "messages_recovered": str(report.messages),
            "messages_from_unfinished_chunk": str(report.salvaged_messages),
        })
    finally:
        writer.close()
    report.channels = len(channels)
    report.schemas = len(schemas)
    return report


_PLACEHOLDER = 0xFFFF_FFFF_FFFF_FFFF  # what a streaming writer puts in a length it will patch


def _reason(exc: Exception) -> str:
    text = f"{type(exc).__name__}: {exc}".rstrip(": ")
    if str(_PLACEHOLDER) in text:
        return "unfinished chunk at the end (writer stopped while filling it)"
    if isinstance(exc, OverflowError):  # the placeholder records length of a whole chunk
        return "unfinished chunk at the end (writer stopped while finishing it)"
    return text


def _unfinished_chunk_records(path: Path):
    """Records of the trailing chunk that does not fit in the file: one whose length was never
    written (the writer died while filling it) or one cut short (see :func:`repair`)."""
    import io
    import struct

    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Channel, Message, Schema

    # Chunk: message_start_time, message_end_time, uncompressed_size, uncompressed_crc,
    # compression (string), records (u64 length + bytes).
    fixed = struct.calcsize("<QQQI")
    with open(path, "rb") as f:
        size = f.seek(0, io.SEEK_END)
        offset = len(MCAP_MAGIC)
        header = b""
        # Walk the top-level record headers (9 bytes each) to the first one that does not fit,
        # or to a chunk that fits but whose header is not finished.
        while offset + 9 <= size:
            f.seek(offset)
            opcode, length = struct.unpack("<BQ", f.read(9))
            if offset + 9 + length <= size:
                if opcode == Opcode.CHUNK and _header_unfinished(f, length, fixed):
                    # The writer ends a chunk by patching its length, then (a second write)
                    # the header's sizes; killed between the two, every compressed byte of
                    # the chunk is on disk, and only this salvage can read them.
                    f.seek(offset + 9)
                    header = f.read(length)
                    break
                offset += 9 + length
                continue
            if opcode == Opcode.CHUNK:  # being written (placeholder length) or cut short
                header = f.read()
            break
    if not header:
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


def _header_unfinished(f, length: int, fixed: int) -> bool:
    """Whether the whole Chunk record of ``length`` bytes at ``f``'s position still has the
    placeholder records length the writer puts there first (mcap's reader cannot skip such a
    chunk: it would read 2^64 bytes)."""
    head = f.read(min(length, fixed + 4))
    if len(head) < fixed + 4:
        return True
    (clen,) = struct.unpack_from("<I", head, fixed)
    end = fixed + 4 + clen
    if length < end + 8:
        return True
    f.seek(clen, 1)
    (records_len,) = struct.unpack("<Q", f.read(8))
    return records_len > length - end - 8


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
        out = args.out if args.out is not None else default_output(path_in)
        check_input(path_in)  # a missing input is the error to report, not the output
        check_output(out)
        if out.exists() and not args.force:
            raise ConfigError("output exists (use --force to overwrite)", source=str(out))
        report = repair(path_in, out)
    print(report.one_line())
    return EXIT_OK
