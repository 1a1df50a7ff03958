"""MCAP recordings by the project's contract: one channel per key, JSON messages with
jsonschema schemas generated from the pydantic models, zstd chunks.

``sequence`` is the message's ``seq``, ``publish_time`` its ``stamp_ns`` and
``log_time`` the instant the recorder received it. The scenario of the run goes into
the file both as a message on the fleet's scenario key and as a metadata record.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import IO

from mcap.records import Channel, Footer, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel

from bus.keys import parse_key
from bus.messages import MESSAGE_TYPES, Message, decode, schema_name
from robots.errors import LogError
from robots.scenario import Scenario

__all__ = [
    "LogReader", "LogWriter", "LoggedMessage", "default_log_path", "message_type_for_topic"]

PROFILE = "formation"
SCENARIO_METADATA = "formation.scenario"


def default_log_path(fleet: str, kind: str = "") -> Path:
    """``logs/<fleet>[-kind]-<UTC timestamp>.mcap`` under the current directory."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path("logs") / f"{fleet}{'-' + kind if kind else ''}-{stamp}.mcap"


def message_type_for_topic(topic: str) -> type[Message] | None:
    """The message model that belongs on ``topic``, or None for a key of no known kind."""
    info = parse_key(topic)
    return None if info is None else MESSAGE_TYPES.get(info.kind)


class LogWriter:
    """Writes a formation recording. Use as a context manager, or call ``close()``.

    ``chunk_size`` bounds how much a crash can lose between ``flush()`` calls; the
    recorder flushes on a timer as well.
    """

    def __init__(self, output: str | Path | IO[bytes], *, chunk_size: int = 256 * 1024) -> None:
        self._own = isinstance(output, str | Path)
        self._stream: IO[bytes] = (
            open(output, "wb") if isinstance(output, str | Path) else output  # noqa: SIM115
        )
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library="formation")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._raw_channels: dict[str, int] = {}
        self._closed = False
        self.message_count = 0
        self.invalid_count = 0

    def _schema_id(self, model: type[BaseModel]) -> int:
        name = schema_name(model)
        if name not in self._schemas:
            data = json.dumps(model.model_json_schema(), separators=(",", ":")).encode()
            self._schemas[name] = self._writer.register_schema(name, "jsonschema", data)
        return self._schemas[name]

    def channel_id(self, topic: str, model: type[BaseModel]) -> int:
        """The channel for ``topic``, registered on first use with ``model``'s schema."""
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(
                topic, "json", self._schema_id(model)
            )
        return self._channels[topic]

    def write_raw(
        self,
        topic: str,
        model: type[BaseModel],
        data: bytes,
        *,
        log_time_ns: int,
        publish_time_ns: int,
        sequence: int,
    ) -> None:
        """Append already-encoded JSON ``data`` (as received off the bus)."""
        self._writer.add_message(
            self.channel_id(topic, model), log_time=log_time_ns, data=data,
            publish_time=publish_time_ns, sequence=sequence & 0xFFFFFFFF,
        )
        self.message_count += 1

    def write_unparsed(self, topic: str, data: bytes, *, log_time_ns: int) -> None:
        """Keep bytes that arrived on ``topic`` but are not a valid message, on a channel of
        their own without a schema, so that nothing received is lost and every schema'd
        channel still validates."""
        if topic not in self._raw_channels:
            self._raw_channels[topic] = self._writer.register_channel(
                topic, "application/octet-stream", 0, {"formation.invalid": "true"}
            )
        self._writer.add_message(
            self._raw_channels[topic], log_time=log_time_ns, data=data,
            publish_time=log_time_ns, sequence=0,
        )
        self.invalid_count += 1
        self.message_count += 1

    def write(self, topic: str, message: BaseModel, *, log_time_ns: int) -> None:
        """Append ``message`` (which must have ``seq`` and ``stamp_ns``)."""
        self.write_raw(
            topic, type(message), message.model_dump_json().encode(),
            log_time_ns=log_time_ns,
            publish_time_ns=int(message.stamp_ns),  # type: ignore[attr-defined]
            sequence=int(message.seq),  # type: ignore[attr-defined]
        )

    def add_scenario(self, fleet: str, scenario: Scenario) -> None:
        """Store the scenario as a metadata record (readable even without the message)."""
        self._writer.add_metadata(
            SCENARIO_METADATA, {"fleet": fleet, "scenario": scenario.model_dump_json()}
        )

    def flush(self) -> None:
        """Close the open chunk and push it to disk: everything so far survives a crash."""
        self._writer.flush()
        self._stream.flush()

    def close(self) -> None:
        """Write the summary and index; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        if self._own:
            self._stream.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


@dataclass(frozen=True)
class LoggedMessage:
    """One message as stored: its channel topic, schema name and raw JSON bytes."""

    topic: str
    schema_name: str
    channel_id: int
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes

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
    before its footer (a crashed writer), ``problem`` what stopped the read, and
    ``schemas``, ``channels`` and ``metadata`` hold what was seen. Messages come in file
    order, which for formation logs is receipt (log-time) order.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.truncated = False
        self.problem: str | None = None
        if not self.path.is_file():
            raise LogError(f"{self.path}: no such file")
        with self.path.open("rb") as f:
            magic = f.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise LogError(f"{self.path}: not an MCAP file (expected MCAP magic, got {magic!r})")

    def messages(self) -> Iterator[LoggedMessage]:
        """Every complete message, in file order."""
        footer_seen = False
        with self.path.open("rb") as f:
            # CRCs catch chunks damaged in place; no record can be longer than the file.
            records = StreamReader(
                f, validate_crcs=True, record_size_limit=max(1, self.path.stat().st_size)
            ).records
            try:
                for record in records:
                    if isinstance(record, McapMessage):
                        channel = self.channels.get(record.channel_id)
                        if channel is None:
                            continue
                        schema = self.schemas.get(channel.schema_id)
                        yield LoggedMessage(
                            topic=channel.topic,
                            schema_name=schema.name if schema else "",
                            channel_id=record.channel_id,
                            log_time_ns=record.log_time,
                            publish_time_ns=record.publish_time,
                            sequence=record.sequence,
                            data=bytes(record.data),
                        )
                    elif isinstance(record, Schema):
                        self.schemas[record.id] = record
                    elif isinstance(record, Channel):
                        self.channels[record.id] = record
                    elif isinstance(record, Metadata):
                        self.metadata[record.name] = dict(record.metadata)
                    elif isinstance(record, Footer):
                        footer_seen = True
            except Exception as exc:  # any decode failure ends the readable part
                self.problem = f"{type(exc).__name__}: {exc}"
        if not footer_seen:
            self.truncated = True
            if self.problem is None:
                self.problem = "file ends before its footer"

    def scenario(self) -> tuple[str, Scenario] | None:
        """(fleet, scenario) from the metadata record, once ``messages()`` has been read."""
        meta = self.metadata.get(SCENARIO_METADATA)
        if meta is None:
            return None
        try:
            return meta["fleet"], Scenario.model_validate_json(meta["scenario"])
        except (KeyError, ValueError) as exc:
            raise LogError(f"{self.path}: scenario metadata does not validate: {exc}") from None
