"""The copier that repair and export share: every record copied unchanged, each message
on the copy of the channel it came on (by id, even where two channels look alike)."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from bus.keys import tick_key
from bus.recording import LogCopier, LogReader
from supervisor.offline.export_cmd import run_export
from supervisor.offline.repair_cmd import repair_log

TOPIC = tick_key("f")
MESSAGES = 12


def _twin_channels(path: Path, *, cut: bool = False) -> None:
    """A log with two channels of the same topic and schema, told apart only by their
    metadata; message data starts with its channel's letter. Also an unused schema, an
    empty channel and a metadata record. ``cut`` drops the summary and footer."""
    out = io.BytesIO()
    writer = Writer(out, chunk_size=64, compression=CompressionType.ZSTD)
    writer.start(profile="formation", library="test")
    schema = writer.register_schema("formation.TickMessage", "jsonschema", b"{}")
    writer.register_schema("unused", "jsonschema", b"{}")
    ids = {letter: writer.register_channel(TOPIC, "json", schema, {"twin": letter})
           for letter in "ab"}
    writer.register_channel("formation/f/empty", "json", schema, {})
    for k in range(MESSAGES):
        letter = "ab"[k % 2]
        writer.add_message(ids[letter], log_time=k, data=f"{letter}{k}".encode(),
                           publish_time=k, sequence=k)
    writer.add_metadata("note", {"kept": "yes"})
    writer.finish()
    data = out.getvalue()
    path.write_bytes(data[: len(data) // 2] if cut else data)


def _by_twin(path: Path) -> dict[str, list[bytes]]:
    found: dict[str, list[bytes]] = {}
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=[TOPIC]):
            found.setdefault(channel.metadata["twin"], []).append(bytes(message.data))
    return found


def _copy(src: Path, dst: Path) -> LogCopier:
    reader = LogReader(src)
    with dst.open("wb") as out:
        writer = Writer(out)
        writer.start()
        copier = LogCopier(reader, writer)
        for message in reader.messages():
            copier.copy_message(message)
        copier.copy_rest()
        writer.finish()
    return copier


def test_a_copy_keeps_each_message_on_its_own_channel_where_two_channels_look_alike(
    tmp_path: Path,
) -> None:
    _twin_channels(src := tmp_path / "twins.mcap")
    _copy(src, dst := tmp_path / "copy.mcap")
    assert _by_twin(dst) == {letter: [f"{letter}{k}".encode() for k in range(MESSAGES)
                                      if "ab"[k % 2] == letter] for letter in "ab"}


def test_a_copy_holds_every_schema_channel_and_metadata_record_of_its_source(
    tmp_path: Path,
) -> None:
    _twin_channels(src := tmp_path / "twins.mcap")
    copier = _copy(src, dst := tmp_path / "copy.mcap")
    assert (copier.message_count, copier.schema_count, copier.channel_count,
            copier.metadata_count) == (MESSAGES, 2, 3, 1)
    with dst.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        assert sorted(s.name for s in summary.schemas.values()) == [
            "formation.TickMessage", "unused"]
        channels = sorted((c.topic, tuple(c.metadata.items())) for c in summary.channels.values())
        assert channels == [(TOPIC, (("twin", "a"),)), (TOPIC, (("twin", "b"),)),
                            ("formation/f/empty", ())]
        assert [(m.name, m.metadata) for m in reader.iter_metadata()] == [
            ("note", {"kept": "yes"})]


def test_a_repair_keeps_each_message_on_its_own_channel(tmp_path: Path) -> None:
    _twin_channels(src := tmp_path / "twins.mcap", cut=True)
    result = repair_log(src, dst := tmp_path / "repaired.mcap")
    assert not result.copied_verbatim and result.message_count > 2
    found = _by_twin(dst)
    assert set(found) == {"a", "b"}
    assert all(data.startswith(letter.encode()) for letter in found for data in found[letter])


def test_an_export_keeps_each_message_on_its_own_channel(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    _twin_channels(src := tmp_path / "twins.mcap")
    assert run_export(src, dst := tmp_path / "export.mcap") == 0
    capsys.readouterr()
    assert _by_twin(dst) == _by_twin(src)
