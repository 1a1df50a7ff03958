"""Writing a formation recording: one channel per key, JSON messages with jsonschema
schemas generated from the pydantic models, zstd chunks, the scenario as metadata."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import IO

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel

from bus.messages import schema_name
from robots.scenario import Scenario

__all__ = [
    "INVALID_METADATA_KEY", "PROFILE", "RAW_ENCODING", "SCENARIO_METADATA", "LogWriter",
    "default_log_path"]

PROFILE = "formation"
"""The MCAP profile of every formation recording."""
SCENARIO_METADATA = "formation.scenario"
"""Name of the metadata record that holds the run's fleet and scenario."""
INVALID_METADATA_KEY = "formation.invalid"
"""Channel metadata key marking bytes kept raw because they were not a valid message."""
RAW_ENCODING = "application/octet-stream"
"""Message encoding of the channels of such raw bytes (they have no schema)."""


def default_log_path(fleet: str, kind: str = "") -> Path:
    """``logs/<fleet>[-kind]-<UTC timestamp>.mcap`` under the current directory."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path("logs") / f"{fleet}{'-' + kind if kind else ''}-{stamp}.mcap"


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
            self._schemas[name] = self._writer.register_schema(
                name, SchemaEncoding.JSONSchema, data)
        return self._schemas[name]

    def channel_id(self, topic: str, model: type[BaseModel]) -> int:
        """The channel for ``topic``, registered on first use with ``model``'s schema."""
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(
                topic, MessageEncoding.JSON, self._schema_id(model)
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
                topic, RAW_ENCODING, 0, {INVALID_METADATA_KEY: "true"}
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
