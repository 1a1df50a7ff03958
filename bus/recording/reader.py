"""Reading a formation recording front to back, keeping everything before a cut or
damage (or, with ``skip_damage``, every chunk that checks out, after it too): messages
with their channel, schemas, channels and metadata records."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Footer, McapRecord, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import MAGIC_SIZE, StreamReader
from mcap.summary import Summary
from pydantic import BaseModel

from bus.keys import parse_key
from bus.messages import MESSAGE_TYPES, Message, decode, schema_name
from bus.recording.chunks import InflateError, chunk_records
from bus.recording.integrity import MCAP_MAGIC, MCAP_READ_ERRORS, LogStatus, read_outcome
from bus.recording.raw import is_raw_channel, unwrap
from bus.recording.salvage import Damage, salvage_records
from bus.recording.writer import RECORDER_METADATA, SCENARIO_METADATA, RecorderCounts
from robots.errors import LogError
from robots.scenario import Scenario

__all__ = ["LogReader", "LoggedMessage", "message_type_for_topic"]

_SUMMARY_ERRORS: tuple[type[BaseException], ...] = (*MCAP_READ_ERRORS, OSError, ValueError)
"""What reading a file's summary may raise when it has none to read."""


_SILENT_ERRORS = {"EndOfFile": "the file ends in the middle of a record"}
"""What an error the ``mcap`` package raises without a message means."""


def _describe(exc: BaseException) -> str:
    """``<error type>: <what happened>``, never with an empty reason."""
    name = type(exc).__name__
    text = str(exc).strip() or _SILENT_ERRORS.get(name, "no reason given by the mcap reader")
    return f"{name}: {text}"


def message_type_for_topic(topic: str) -> type[Message] | None:
    """The message model that belongs on ``topic``, or None for a key of no known kind."""
    info = parse_key(topic)
    return None if info is None else MESSAGE_TYPES.get(info.kind)


@dataclass(frozen=True)
class LoggedMessage:
    """One message as stored: its channel topic, schema name and raw JSON bytes.

    ``raw`` marks a message of the raw channel (``bus.recording.raw``): its ``topic`` is
    that channel's and its ``data`` the envelope; ``received()`` gives the topic it came
    on and its bytes."""

    topic: str
    schema_name: str
    channel_id: int
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes
    raw: bool = False

    def received(self) -> tuple[str, bytes]:
        """(topic, bytes) as the recorder received them: out of the envelope for a raw
        message (raises ``LogError`` for a damaged one), as stored for any other."""
        return unwrap(self.data) if self.raw else (self.topic, self.data)

    def decoded(self) -> BaseModel:
        """The message as its pydantic model (raises MessageError if it does not validate)."""
        model = message_type_for_topic(self.topic)
        if model is None or schema_name(model) != self.schema_name:
            raise LogError(
                f"topic {self.topic!r}: no formation message type for schema {self.schema_name!r}"
            )
        return decode(model, self.data)


class LogReader:
    """Reads a recording front to back, tolerating a file cut short or corrupt at the end.

    Iterate ``messages()`` once; afterwards ``truncated`` tells whether the file ended
    before its footer (a crashed writer), ``problem`` what stopped the read (or, with
    ``skip_damage``, the first damage), and ``schemas``, ``channels`` and ``metadata``
    hold what was seen (``attachments`` too, with ``keep_attachments``). Messages come in
    file order, which for formation logs is receipt
    (log-time) order.

    Chunks are inflated within the bound of ``bus.recording.chunks``. By default the read
    ends at the first damage, and a chunk past the bound is damage that also sets
    ``refused`` (``messages()`` itself never raises). With ``skip_damage`` it goes on past
    both
    it (``bus.recording.salvage``): every chunk that checks out is read, ``damage`` lists
    the byte ranges skipped, and channels declared only in a lost chunk are taken from
    the file's summary when it has a readable one.
    """

    def __init__(self, path: str | Path, *, skip_damage: bool = False,
                 keep_attachments: bool = False) -> None:
        self.path = Path(path)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: list[Attachment] = []
        self._keep_attachments = keep_attachments
        self.truncated = False
        self.problem: str | None = None
        self.skip_damage = skip_damage
        self.damage: list[Damage] = []
        self._raw_channels: set[int] = set()
        self.refused: str | None = None
        """Why the read stopped at a chunk that would inflate past its bound (without
        ``skip_damage``), else None: see ``check_not_refused``."""
        if not self.path.is_file():
            raise LogError(f"{self.path}: no such file")
        with self.path.open("rb") as f:
            magic = f.read(MAGIC_SIZE)
        if magic != MCAP_MAGIC:
            raise LogError(f"{self.path}: not an MCAP file (expected MCAP magic, got {magic!r})")

    def messages(self) -> Iterator[LoggedMessage]:
        """Every complete message, in file order."""
        if self.skip_damage:
            yield from self._salvaged()
            return
        footer_seen = False
        with self.path.open("rb") as f:
            # CRCs catch chunks damaged in place; no record can be longer than the file.
            # Chunks come whole and are inflated here, within their bound.
            records = StreamReader(
                f, emit_chunks=True, validate_crcs=True,
                record_size_limit=max(1, self.path.stat().st_size),
            ).records
            try:
                for record in records:
                    inner = chunk_records(record) if isinstance(record, Chunk) else (record,)
                    for item in inner:
                        message = self._take(item)
                        if message is not None:
                            yield message
                    footer_seen = footer_seen or isinstance(record, Footer)
            except InflateError as exc:  # before the damage it also is
                self.problem = _describe(exc)
                self.refused = str(exc)
            except MCAP_READ_ERRORS as exc:  # damage ends the readable part
                self.problem = _describe(exc)
        if not footer_seen:
            self.truncated = True
            if self.problem is None:
                self.problem = "file ends before its footer"

    def _salvaged(self) -> Iterator[LoggedMessage]:
        self._channels_from_summary()
        footer_seen = False
        for item in salvage_records(self.path):
            if isinstance(item, Damage):
                self.damage.append(item)
                if self.problem is None:
                    self.problem = item.reason
                continue
            message = self._take(item)
            if message is not None:
                yield message
            footer_seen = footer_seen or isinstance(item, Footer)
        if not footer_seen:
            self.truncated = True
            if self.problem is None:  # the file ends where a record would start
                self.problem = f"EndOfFile: {_SILENT_ERRORS['EndOfFile']}"

    def _take(self, record: McapRecord) -> LoggedMessage | None:
        """Note a schema, channel or metadata record; a message as a ``LoggedMessage``."""
        if isinstance(record, McapMessage):
            channel = self.channels.get(record.channel_id)
            if channel is None:
                return None
            schema = self.schemas.get(channel.schema_id)
            return LoggedMessage(
                topic=channel.topic, schema_name=schema.name if schema else "",
                channel_id=record.channel_id, log_time_ns=record.log_time,
                publish_time_ns=record.publish_time, sequence=record.sequence,
                data=bytes(record.data), raw=record.channel_id in self._raw_channels,
            )
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
            if is_raw_channel(record.metadata):
                self._raw_channels.add(record.id)
            else:
                self._raw_channels.discard(record.id)
        elif isinstance(record, Metadata):
            self.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Attachment) and self._keep_attachments:
            self.attachments.append(record)
        return None

    def _channels_from_summary(self) -> None:
        """Schemas and channels outside chunks (the summary section's), found by a pass
        that jumps over chunks: a lost chunk may have been the one declaring a channel."""
        for item in salvage_records(self.path, decode_chunks=False):
            if isinstance(item, Schema | Channel):
                self._take(item)

    def check_not_refused(self) -> None:
        """Raise ``LogError`` if the read stopped at a chunk that would inflate past its
        bound: a file made to exhaust a reader, which the commands that analyse, export
        or replay refuse in one line (``formation repair`` reads past it)."""
        if self.refused is not None:
            raise LogError(f"{self.path}: {self.refused}; refusing to read on (formation "
                           "repair keeps the rest)")

    def status(self) -> tuple[LogStatus, str | None]:
        """How the read ended (``complete``, ``truncated`` or ``corrupt``) and what stopped
        it, once ``messages()`` has been consumed."""
        return read_outcome(self.path, truncated=self.truncated, problem=self.problem)

    def recorder_counts(self) -> RecorderCounts | None:
        """What the recorder received, wrote and dropped, from the metadata record it
        writes as it finishes the file; None for a file without one (cut short, or not
        written by a recorder). Read from the summary, so ``messages()`` need not be."""
        if RECORDER_METADATA in self.metadata:
            return RecorderCounts.from_metadata(self.metadata[RECORDER_METADATA])
        try:
            with self.path.open("rb") as f:
                reader = make_reader(f)
                for record in reader.iter_metadata():
                    if record.name == RECORDER_METADATA:
                        return RecorderCounts.from_metadata(dict(record.metadata))
        except _SUMMARY_ERRORS:  # no summary to read it from
            return None
        return None

    def summary(self) -> Summary | None:
        """The file's summary section (channels, statistics, chunk indexes), read without
        a message; None for a file without a readable one (cut short, say)."""
        try:
            with self.path.open("rb") as f:
                return make_reader(f).get_summary()
        except _SUMMARY_ERRORS:
            return None

    def declared_topics(self) -> list[str] | None:
        """The topic of every channel the file's summary declares, without reading a
        message (a command can refuse a file it cannot handle before a pass over it);
        None for a file without a readable summary."""
        summary = self.summary()
        if summary is None:
            return None
        return [channel.topic for channel in summary.channels.values()]

    def scenario(self) -> tuple[str, Scenario] | None:
        """(fleet, scenario) from the metadata record, once ``messages()`` has been read."""
        meta = self.metadata.get(SCENARIO_METADATA)
        if meta is None:
            return None
        try:
            return meta["fleet"], Scenario.model_validate_json(meta["scenario"])
        except (KeyError, ValueError) as exc:
            raise LogError(f"{self.path}: scenario metadata does not validate: {exc}") from None
