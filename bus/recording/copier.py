"""Copying what a ``LogReader`` reads into a new MCAP file, unchanged: schemas, channels,
messages (times, sequence, bytes) and metadata records."""

from __future__ import annotations

from mcap.writer import Writer

from bus.recording.reader import LoggedMessage, LogReader

__all__ = ["MAX_CHANNELS", "LogCopier"]

MAX_CHANNELS = 65_535
"""Channels an MCAP file can hold: ids are 16-bit, and 0 is none."""


class LogCopier:
    """Copies records of ``reader`` into ``writer`` (started, not yet finished) under the
    output's own ids: each schema and channel is registered once, on first use, and
    looked up by its id in the source.

    Call ``copy_message`` for each message of ``reader.messages()`` to keep, then
    ``copy_rest`` for what the source declared but no copied message used (schemas,
    empty channels) and its metadata records; then finish the writer. Other records
    (Foxglove messages, say) may go into the same writer on channels of their own.
    """

    def __init__(self, reader: LogReader, writer: Writer) -> None:
        self._reader = reader
        self._writer = writer
        self._schema_ids: dict[int, int] = {}
        self._channel_ids: dict[int, int] = {}
        self.message_count = 0
        self.metadata_count = 0

    @property
    def schema_count(self) -> int:
        """Schemas written so far."""
        return len(self._schema_ids)

    @property
    def channel_count(self) -> int:
        """Channels written so far."""
        return len(self._channel_ids)

    def has_channel(self, source_id: int) -> bool:
        """Whether the source's channel ``source_id`` has been copied."""
        return source_id in self._channel_ids

    def copy_message(self, message: LoggedMessage) -> None:
        """Append ``message`` on the copy of its channel."""
        self._writer.add_message(
            self.channel_id(message.channel_id), log_time=message.log_time_ns,
            data=message.data, publish_time=message.publish_time_ns, sequence=message.sequence,
        )
        self.message_count += 1

    def copy_rest(self) -> None:
        """Copy every schema and channel not copied yet, then the metadata records (call
        once the source has been read to its end)."""
        for schema_id in self._reader.schemas:
            self.schema_id(schema_id)
        for channel_id in self._reader.channels:
            self.channel_id(channel_id)
        for name, data in self._reader.metadata.items():
            self._writer.add_metadata(name, dict(data))
            self.metadata_count += 1

    def schema_id(self, source_id: int) -> int:
        """The output's id of the source's schema ``source_id`` (0, no schema, stays 0)."""
        schema = self._reader.schemas.get(source_id) if source_id else None
        if schema is None:
            return 0
        out_id = self._schema_ids.get(source_id)
        if out_id is None:
            out_id = self._schema_ids[source_id] = self._writer.register_schema(
                schema.name, schema.encoding, bytes(schema.data)
            )
        return out_id

    def channel_id(self, source_id: int) -> int:
        """The output's id of the source's channel ``source_id``, copied on first use."""
        out_id = self._channel_ids.get(source_id)
        if out_id is None:
            channel = self._reader.channels[source_id]
            out_id = self._channel_ids[source_id] = self._writer.register_channel(
                channel.topic, channel.message_encoding, self.schema_id(channel.schema_id),
                dict(channel.metadata),
            )
        return out_id
