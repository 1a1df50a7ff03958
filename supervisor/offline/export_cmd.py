"""``formation export --foxglove``: a copy of a recording with Foxglove 3D messages beside it.

Every original schema, channel, message (log and publish time, sequence, bytes) and
metadata record is copied unchanged. For each robot state two messages are added, at the
state's log and publish time: a ``foxglove.FrameTransform`` on ``formation/<fleet>/tf``
and a ``foxglove.SceneUpdate`` on ``formation/<fleet>/scene`` (see ``bus.foxglove``).
Robots are drawn with the geometry of the scenario stored in the log.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from bus.foxglove import (
    FRAME_TRANSFORM,
    SCENE_UPDATE,
    FleetScene,
    frame_transform,
    scenario_geometry,
    scene_topic,
    schema_data,
    transform_topic,
)
from bus.keys import parse_key
from bus.messages import MessageError, RobotState, ScenarioMessage, decode, schema_name
from bus.recording import MAX_CHANNELS, PROFILE, LogCopier, LoggedMessage, LogReader
from robots.errors import LogError
from robots.scenario import RobotDefaults, Scenario
from supervisor.offline.progress import ScanProgress

__all__ = ["run_export"]

_STATE_SCHEMA = schema_name(RobotState)
GeometryOf = Callable[[str], RobotDefaults]


def _stored_scenario(log_path: Path) -> Scenario | None:
    """The run's scenario: the first metadata record or scenario message in the log."""
    reader = LogReader(log_path)
    for msg in reader.messages():
        with contextlib.suppress(LogError):  # a broken record: try the scenario message
            found = reader.scenario()
            if found is not None:
                return found[1]
        info = parse_key(msg.topic)
        if info is not None and info.kind == "scenario":
            with contextlib.suppress(MessageError):
                return decode(ScenarioMessage, msg.data).scenario
    reader.check_not_refused()
    return None


def _too_many_channels(detail: str) -> LogError:
    return LogError(f"the export needs more than the {MAX_CHANNELS:,} channels an MCAP file "
                    f"can hold ({detail})")


class _Export:
    """The output file: the original records copied one to one, Foxglove channels per
    fleet beside them."""

    def __init__(self, writer: Writer, reader: LogReader, geometry: GeometryOf) -> None:
        self._writer = writer
        self._reader = reader
        self._copier = LogCopier(reader, writer)
        self._scene = FleetScene(geometry)
        self._foxglove_schemas: dict[str, int] = {}
        self._foxglove_channels: dict[str, tuple[int, list[int]]] = {}
        self.transforms = 0
        self.undecodable_states = 0
        self.foxglove_topics: list[str] = []

    @property
    def copied(self) -> int:
        """Original messages copied so far."""
        return self._copier.message_count

    def _make_room(self, channels: int) -> None:
        """Raise ``LogError`` unless ``channels`` more channels fit in the output."""
        have = self._copier.channel_count + len(self._foxglove_channels)
        if have + channels > MAX_CHANNELS:
            raise _too_many_channels(f"{have:,} written, {channels:,} more needed: the log's "
                                     "own plus 2 Foxglove channels a fleet")

    def copy(self, msg: LoggedMessage) -> None:
        if not self._copier.has_channel(msg.channel_id):
            self._make_room(1)
        self._copier.copy_message(msg)

    def _foxglove(self, topic: str, schema: str, payload: object, msg: LoggedMessage) -> None:
        if topic not in self._foxglove_channels:
            self._make_room(1)
            if schema not in self._foxglove_schemas:
                self._foxglove_schemas[schema] = self._writer.register_schema(
                    schema, SchemaEncoding.JSONSchema, schema_data(schema)
                )
            channel = self._writer.register_channel(
                topic, MessageEncoding.JSON, self._foxglove_schemas[schema])
            self._foxglove_channels[topic] = (channel, [0])
            self.foxglove_topics.append(topic)
        channel, counter = self._foxglove_channels[topic]
        self._writer.add_message(
            channel, log_time=msg.log_time_ns, publish_time=msg.publish_time_ns,
            sequence=counter[0] & 0xFFFFFFFF,
            data=json.dumps(payload, separators=(",", ":")).encode(),
        )
        counter[0] += 1

    def add_foxglove(self, msg: LoggedMessage) -> None:
        """The 3D messages of ``msg`` when it is a robot state; nothing otherwise."""
        info = parse_key(msg.topic)
        if info is None or info.kind != "state" or msg.schema_name != _STATE_SCHEMA:
            return
        try:
            state = decode(RobotState, msg.data)
        except MessageError:
            self.undecodable_states += 1
            return
        self._foxglove(transform_topic(info.fleet), FRAME_TRANSFORM, frame_transform(state), msg)
        self._foxglove(scene_topic(info.fleet), SCENE_UPDATE, self._scene.update(state), msg)
        self.transforms += 1

    def finish(self) -> None:
        """Copy what the log declared but never used (schemas, empty channels) and its
        metadata records."""
        self._make_room(sum(not self._copier.has_channel(c) for c in self._reader.channels))
        self._copier.copy_rest()


def _check_room(reader: LogReader) -> None:
    """Refuse at once a log whose summary already declares more channels than the export
    can hold with its Foxglove channels (the pass itself checks every file as it goes)."""
    topics = reader.declared_topics()
    if topics is None:
        return
    fleets = {info.fleet for topic in topics
              if (info := parse_key(topic)) is not None and info.kind == "state"}
    if len(topics) + 2 * len(fleets) > MAX_CHANNELS:
        raise _too_many_channels(f"the log declares {len(topics):,}, plus 2 Foxglove "
                                 f"channels for each of its {len(fleets):,} fleets")


def run_export(log_path: Path, foxglove_out: Path) -> int:
    """Write ``foxglove_out``: ``log_path`` copied unchanged plus Foxglove 3D messages.

    Raises ``LogError`` when ``log_path`` is missing or not MCAP; a log cut short is
    exported up to its last complete chunk, with a warning on stderr.
    """
    reader = LogReader(log_path)
    if foxglove_out.resolve() == log_path.resolve():
        raise LogError(f"{foxglove_out}: the export would overwrite its input; "
                       "expected a different output path")
    _check_room(reader)
    scenario = _stored_scenario(log_path)
    if scenario is None:
        print(f"warning: {log_path} holds no scenario; drawing robots with the default "
              "geometry", file=sys.stderr)
    foxglove_out.parent.mkdir(parents=True, exist_ok=True)
    partial = foxglove_out.with_name(foxglove_out.name + ".part")
    try:
        with partial.open("wb") as stream:
            writer = Writer(stream, compression=CompressionType.ZSTD)
            writer.start(profile=PROFILE, library="formation export")
            export = _Export(writer, reader, scenario_geometry(scenario))
            with ScanProgress(f"exporting {log_path}", reader) as bar:
                for msg in reader.messages():
                    export.copy(msg)
                    export.add_foxglove(msg)
                    bar.seen(msg.log_time_ns)
            reader.check_not_refused()
            export.finish()
            writer.finish()
        os.replace(partial, foxglove_out)
    finally:
        partial.unlink(missing_ok=True)
    if reader.truncated:
        print(f"warning: {log_path} was cut short ({reader.problem}); "
              f"exported its {export.copied} complete messages", file=sys.stderr)
    if export.undecodable_states:
        print(f"warning: {export.undecodable_states} robot states did not decode and have no "
              "3D messages", file=sys.stderr)
    print(f"wrote {foxglove_out}: {export.copied} messages on {len(reader.channels)} channels "
          f"copied, {export.transforms} {FRAME_TRANSFORM} and {export.transforms} "
          f"{SCENE_UPDATE} added on {', '.join(export.foxglove_topics) or 'no topics'}")
    return 0
