"""Several recordings of one run (a recorder per host, ``bus.recording.per_host``) read
as one: messages merged by log time, schemas and channels de-duplicated; and that one
run written to a single MCAP file (``write_merged``).

Channels are one per (topic, message encoding, schema), a schema one per (name,
encoding, data): what several files declare alike is declared once. The same topic with
a different schema, or a different encoding, in two files is a conflict (two versions of
the recorder, say), refused naming both files. Channels without a schema (the raw
channel, old files' invalid bytes) never conflict.

Each input is read front to back with ``LogReader`` (past damage with ``skip_damage``, as
``formation repair`` does: a file cut short gives every complete chunk). A recorder
writes in receipt order, which is log-time order but for samples its zenoh threads
stamped in the other order; each input is put in log-time order within a window of
``REORDER_WINDOW`` messages, and an input further out of order than that is refused.
Messages of equal log time keep the order of the inputs, then of their file.
"""

from __future__ import annotations

import dataclasses
import heapq
import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import IO

from mcap.records import Attachment, Channel, Schema
from mcap.writer import CompressionType, Writer

from bus.recording.clock import CLOCK_METADATA
from bus.recording.integrity import LogStatus, check_log_start
from bus.recording.reader import LoggedMessage, LogReader
from bus.recording.writer import PROFILE, RECORDER_METADATA, SCENARIO_METADATA, RecorderCounts
from robots.errors import LogError
from robots.scenario import Scenario

__all__ = ["MERGE_METADATA", "REORDER_WINDOW", "LogSet", "MergeCounts", "MergeError",
           "write_merged"]

MERGE_METADATA = "formation.merge"
"""Name of the metadata record of a merged file: its inputs, by label and file."""
REORDER_WINDOW = 20_000
"""Messages of one input that may come (in file order) before one of an earlier log
time: about 1 s of a 400-robot host at 50 Hz, some 10 MB held per input."""
_LIBRARY = "formation merge"
_CHUNK_BYTES = 1024 * 1024


class MergeError(LogError):
    """Recordings that cannot be read as one run (a conflict between them, an input out
    of log-time order, the same file twice)."""


_SchemaKey = tuple[str, str, bytes]
"""A schema as its name, encoding and data."""
_ChannelKey = tuple[str, str, _SchemaKey | None]
"""A channel as its topic, message encoding and schema (None: no schema)."""


@dataclass(frozen=True)
class _Input:
    """One input: its reader, its position among the inputs, its messages read so far."""

    index: int
    reader: LogReader
    counted: list[int] = dataclasses.field(default_factory=lambda: [0])

    @property
    def path(self) -> Path:
        return self.reader.path

    @property
    def message_count(self) -> int:
        return self.counted[0]


@dataclass(frozen=True)
class MergeCounts:
    """What ``write_merged`` wrote."""

    messages: int
    channels: int
    schemas: int
    metadata: int
    attachments: int


def _check_distinct(paths: Sequence[Path]) -> None:
    seen: dict[tuple[int, int], Path] = {}
    for path in paths:
        st = path.stat()
        if (st.st_dev, st.st_ino) in seen:
            raise MergeError(f"{path}: the same file as {seen[(st.st_dev, st.st_ino)]}; "
                             "give each recording once")
        seen[(st.st_dev, st.st_ino)] = path


class LogSet:
    """The recordings at ``paths`` read as one run.

    Iterate ``messages()`` once: every complete message of every input, in log-time
    order, each ``channel_id`` the set's own (``channels``, ``schemas``: the de-duplicated
    records, under the set's ids). Afterwards ``truncated``, ``problem`` and
    ``status()`` say how the reads ended (of the first input that did not end whole),
    ``inputs_read()`` each input's outcome, and ``scenario()`` the run's scenario.

    Raises ``LogError`` naming an input that is missing, unreadable or not MCAP, and
    ``MergeError`` for the same file given twice; ``messages()`` raises ``MergeError``
    on a conflict between inputs or an input out of log-time order.
    """

    def __init__(self, paths: Sequence[str | Path], *, skip_damage: bool = False,
                 keep_attachments: bool = False) -> None:
        if not paths:
            raise LogError("no recording given")
        resolved = [Path(p) for p in paths]
        for path in resolved:
            check_log_start(path)  # missing, unreadable, not MCAP: one line naming it
        _check_distinct(resolved)
        self.paths = resolved
        self._inputs = [_Input(i, LogReader(p, skip_damage=skip_damage,
                                            keep_attachments=keep_attachments))
                        for i, p in enumerate(resolved)]
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self._schema_ids: dict[_SchemaKey, int] = {}
        self._channel_ids: dict[_ChannelKey, int] = {}
        self._source_channels: dict[tuple[int, int], int] = {}
        self._schema_of_topic: dict[str, tuple[_ChannelKey, int]] = {}

    @property
    def path(self) -> str:
        """The inputs, for a report's heading: ``a.mcap + b.mcap``."""
        return " + ".join(str(p) for p in self.paths)

    @property
    def readers(self) -> list[LogReader]:
        return [i.reader for i in self._inputs]

    # -- messages --------------------------------------------------------------------------

    def messages(self) -> Iterator[LoggedMessage]:
        """Every complete message of every input, in log-time order, on the set's channels."""
        for channel_id, message in self.merged():
            yield dataclasses.replace(message, channel_id=channel_id)

    def merged(self) -> Iterator[tuple[int, LoggedMessage]]:
        """Every complete message of every input in log-time order, with the set's id of
        its channel (the message keeps its input's)."""
        streams = [self._in_order(i) for i in self._inputs]
        for _, index, _, message in heapq.merge(*streams):
            yield self._channel_id(self._inputs[index], message.channel_id), message
        for i in self._inputs:  # channels no message used, with their schemas
            for source_id in i.reader.channels:
                self._channel_id(i, source_id)

    def _in_order(self, source: _Input) -> Iterator[tuple[int, int, int, LoggedMessage]]:
        """``source``'s messages as (log time, input, position, message), in log-time
        order within ``REORDER_WINDOW``."""
        window = REORDER_WINDOW
        pending: list[tuple[int, int, int, LoggedMessage]] = []
        released = -1
        for n, message in enumerate(source.reader.messages()):
            source.counted[0] = n + 1
            t = message.log_time_ns
            if t < released:
                raise MergeError(
                    f"{source.path}: a message logged at {t} ns comes after more than "
                    f"{window:,} of later log times; it is not in log-time order "
                    "(formation merge reorders within that many)")
            heapq.heappush(pending, (t, source.index, n, message))
            if len(pending) > window:
                item = heapq.heappop(pending)
                released = item[0]
                yield item
        while pending:
            yield heapq.heappop(pending)

    def _channel_id(self, source: _Input, source_id: int) -> int:
        """The set's id of ``source``'s channel ``source_id``, registered on first use."""
        known = self._source_channels.get((source.index, source_id))
        if known is not None:
            return known
        channel = source.reader.channels[source_id]
        schema = source.reader.schemas.get(channel.schema_id) if channel.schema_id else None
        schema_key = None if schema is None else (schema.name, schema.encoding,
                                                  bytes(schema.data))
        key: _ChannelKey = (channel.topic, channel.message_encoding, schema_key)
        if schema_key is not None:
            self._check_conflict(source, key)
        out_id = self._channel_ids.get(key)
        if out_id is None:
            schema_id = 0 if schema_key is None else self._schema_id(schema_key)
            out_id = self._channel_ids[key] = len(self._channel_ids) + 1
            self.channels[out_id] = Channel(
                id=out_id, topic=channel.topic, message_encoding=channel.message_encoding,
                schema_id=schema_id, metadata=dict(channel.metadata))
        self._source_channels[(source.index, source_id)] = out_id
        return out_id

    def _schema_id(self, key: _SchemaKey) -> int:
        out_id = self._schema_ids.get(key)
        if out_id is None:
            out_id = self._schema_ids[key] = len(self._schema_ids) + 1
            self.schemas[out_id] = Schema(id=out_id, name=key[0], encoding=key[1], data=key[2])
        return out_id

    def _check_conflict(self, source: _Input, key: _ChannelKey) -> None:
        """Refuse a topic that another input declares with another schema or encoding."""
        topic = key[0]
        first = self._schema_of_topic.setdefault(topic, (key, source.index))
        if first[0] == key or first[1] == source.index:
            return
        (_, encoding, schema), (_, first_encoding, first_schema) = key, first[0]
        assert schema is not None and first_schema is not None
        if encoding != first_encoding:
            what = f"message encoding {encoding!r} against {first_encoding!r}"
        elif schema[:2] != first_schema[:2]:
            what = (f"schema {schema[0]!r} ({schema[1]}) against {first_schema[0]!r} "
                    f"({first_schema[1]})")
        else:
            what = (f"schema {schema[0]!r} with other data ({len(schema[2]):,} against "
                    f"{len(first_schema[2]):,} bytes)")
        raise MergeError(f"topic {topic!r}: {source.path} has {what} in "
                         f"{self._inputs[first[1]].path}; these are not recordings of one "
                         "run by one version of the recorder")

    # -- how the reads ended ---------------------------------------------------------------

    @property
    def truncated(self) -> bool:
        return any(r.truncated for r in self.readers)

    @property
    def problem(self) -> str | None:
        """What stopped the read of the first input that did not end whole, naming it."""
        for r in self.readers:
            if r.truncated or r.problem is not None:
                return f"{r.path}: {r.problem}"
        return None

    def status(self) -> tuple[LogStatus, str | None]:
        """The worst outcome of the inputs' reads (``corrupt`` over ``truncated`` over
        ``complete``) and what stopped it, naming the input."""
        worst: tuple[LogStatus, str | None] = ("complete", None)
        for r in self.readers:
            status, problem = r.status()
            if status == "corrupt" or (status == "truncated" and worst[0] == "complete"):
                worst = (status, f"{r.path}: {problem}")
        return worst

    def inputs_read(self) -> list[tuple[Path, LogStatus, str | None, int]]:
        """Each input's path, how its read ended, what stopped it, and its message count
        (once ``messages()`` has been consumed)."""
        return [(i.path, *i.reader.status(), i.message_count) for i in self._inputs]

    def check_not_refused(self) -> None:
        for r in self.readers:
            r.check_not_refused()

    def recorder_counts(self) -> RecorderCounts | None:
        """The recorders' counts summed over the inputs that have them; None if none has."""
        counts = [c for r in self.readers if (c := r.recorder_counts()) is not None]
        if not counts:
            return None
        return RecorderCounts(**{f.name: sum(getattr(c, f.name) for c in counts)
                                 for f in fields(RecorderCounts)})

    def scenario(self) -> tuple[str, Scenario] | None:
        """(fleet, scenario) of the run, from the inputs' metadata (once ``messages()``
        has been read); raises ``MergeError`` when two inputs hold different ones."""
        found: tuple[str, Scenario, Path] | None = None
        for r in self.readers:
            stored = r.scenario()
            if stored is None:
                continue
            if found is None:
                found = (*stored, r.path)
            elif (stored[0], stored[1]) != found[:2]:
                raise MergeError(f"{r.path}: fleet {stored[0]!r}, scenario {stored[1].name!r} "
                                 f"differs from that of {found[2]} (fleet {found[0]!r}, "
                                 f"scenario {found[1].name!r}): not recordings of one run")
        return None if found is None else found[:2]

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """The set's metadata records, as ``write_merged`` writes them: the scenario and
        the summed recorder counts of the run, the inputs (``formation.merge``), and
        every record of every input under ``<name>/<label>`` (its host, else its file
        name)."""
        out: dict[str, dict[str, str]] = {}
        stored = self.scenario()
        if stored is not None:
            out[SCENARIO_METADATA] = {"fleet": stored[0],
                                      "scenario": stored[1].model_dump_json()}
        counts = self.recorder_counts()
        if counts is not None:
            out[RECORDER_METADATA] = counts.as_metadata()
        labels = self.labels()
        out[MERGE_METADATA] = {"inputs": json.dumps(
            [{"label": label, "file": str(p)} for label, p in zip(labels, self.paths,
                                                                   strict=True)])}
        for label, r in zip(labels, self.readers, strict=True):
            for name, data in r.metadata.items():
                out[f"{name}/{label}"] = dict(data)
        return out

    def labels(self) -> list[str]:
        """A name for each input: the host its ``formation.clock`` record names, else its
        file name; ``#<n>`` added where two would be the same."""
        names = [r.metadata.get(CLOCK_METADATA, {}).get("host") or r.path.name
                 for r in self.readers]
        return [name if names.count(name) == 1 else f"{name}#{i + 1}"
                for i, name in enumerate(names)]

    @property
    def attachments(self) -> list[Attachment]:
        return [a for r in self.readers for a in r.attachments]


def write_merged(logs: LogSet, output: IO[bytes], *,
                 seen: Callable[[int], None] | None = None) -> MergeCounts:
    """Write every message of ``logs`` in log-time order into ``output`` as one valid MCAP
    file, with the set's channels and schemas (registered on first use, then those no
    message used), its metadata records and every input's attachments;
    ``seen(log_time_ns)`` is called for each message written."""
    writer = Writer(output, chunk_size=_CHUNK_BYTES, compression=CompressionType.ZSTD)
    writer.start(profile=PROFILE, library=_LIBRARY)
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}

    def channel_id(set_id: int) -> int:
        out = channel_ids.get(set_id)
        if out is None:
            channel = logs.channels[set_id]
            schema_id = 0
            if channel.schema_id:
                schema_id = schema_ids.get(channel.schema_id, 0)
                if not schema_id:
                    schema = logs.schemas[channel.schema_id]
                    schema_id = schema_ids[channel.schema_id] = writer.register_schema(
                        schema.name, schema.encoding, schema.data)
            out = channel_ids[set_id] = writer.register_channel(
                channel.topic, channel.message_encoding, schema_id, dict(channel.metadata))
        return out

    messages = 0
    for set_id, message in logs.merged():
        writer.add_message(channel_id(set_id), log_time=message.log_time_ns,
                           data=message.data, publish_time=message.publish_time_ns,
                           sequence=message.sequence)
        messages += 1
        if seen is not None:
            seen(message.log_time_ns)
    for set_id in logs.channels:
        channel_id(set_id)
    metadata = logs.metadata
    for name, data in metadata.items():
        writer.add_metadata(name, data)
    attachments = logs.attachments
    for a in attachments:
        writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, bytes(a.data))
    writer.finish()
    return MergeCounts(messages=messages, channels=len(channel_ids), schemas=len(schema_ids),
                       metadata=len(metadata), attachments=len(attachments))
