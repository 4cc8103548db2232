"""ROS-free bag reading: ROS 2 (sqlite3 ``.db3`` / ``.mcap``, directory or file) and ROS 1 ``.bag``.

:class:`BagSource` wraps ``rosbags.highlevel.AnyReader`` and yields every message as CDR bytes
(what an rclpy publisher sends as is), converting ROS 1 payloads byte-wise with rosbags'
converter (``Typestore.ros1_to_cdr``; types whose wire format differs between ROS 1 and ROS 2 are
migrated field by field, as ``rosbags-convert`` does). Types are resolved from the bag's embedded
definitions and else from the ROS 2 Jazzy type store.

One real-world quirk is handled: rosbag2 directories whose ``metadata.yaml`` QoS profiles differ
from the ones stored in the database (upstream rosbag2 test bags) make rosbags match no
connection and yield nothing; such bags are read from their storage files instead, with a warning.

Damaged files: a corrupted chunk in the middle of an MCAP file is skipped with a warning naming its
byte offset (the other chunks play); a truncated file is refused at open with a message saying
"truncated" (its summary and footer are missing).
"""

from __future__ import annotations

import heapq
import types
from collections.abc import Callable, Collection, Generator, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

from rosbags.convert.converter import STATIC_MSGTYPE_RENAMES, generate_message_converter
from rosbags.highlevel import AnyReader
from rosbags.interfaces import ConnectionExtRosbag1, ConnectionExtRosbag2, QosDurability
from rosbags.rosbag2.reader import DirectoryReader
from rosbags.rosbag2.storage_mcap import McapReader, msgsrc
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore


class BagError(ValueError):
    """The bag cannot be opened or read."""


@dataclass(frozen=True)
class TopicInfo:
    """One recorded topic: name, ROS 2 message type (``pkg/msg/Name``), message count, latching."""

    topic: str
    msgtype: str
    count: int
    latched: bool = False  # ROS 1 ``latching=1`` or ROS 2 TRANSIENT_LOCAL offered QoS


@dataclass(frozen=True)
class BagMessage:
    """One recorded message with its log (receive) time and CDR payload."""

    topic: str
    msgtype: str
    log_time_ns: int
    cdr: bytes


@dataclass
class _Topic:
    msgtype: str
    count: int = 0
    latched: bool = False
    to_cdr: Callable[[bytes], object] | None = None  # None: payload is CDR already


@dataclass
class BagSource:
    """A bag opened for reading (use as a context manager)."""

    path: Path
    warnings: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        self._reader: AnyReader | None = None
        self._topics: dict[str, _Topic] = {}
        self.typestore: Typestore = get_typestore(Stores.ROS2_JAZZY)

    # -- opening -----------------------------------------------------------------------------
    def __enter__(self) -> BagSource:
        self.open()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def open(self) -> None:
        """Open the bag and prepare the per-topic CDR converters."""
        if not self.path.exists():
            raise BagError(f"bag {str(self.path)!r} does not exist")
        try:
            reader = self._open_reader([self.path])
            mismatched = _rosbag2_storage_paths_if_qos_mismatch(reader)
            if mismatched:
                reader.close()
                self.warnings.append(
                    f"bag {self.path}: metadata.yaml QoS profiles differ from the storage's; "
                    f"reading {', '.join(p.name for p in mismatched)} directly"
                )
                reader = self._open_reader(mismatched)
        except BagError:
            raise
        except Exception as err:  # rosbags raises several unrelated exception types
            raise BagError(f"cannot open bag {str(self.path)!r}: {_describe(err)}") from err
        for storage in _mcap_storages(reader):
            storage.messages = types.MethodType(_chunk_skipping_messages(self.warnings), storage)
        self._reader = reader
        self._prepare_topics(reader)

    def _open_reader(self, paths: list[Path]) -> AnyReader:
        reader = AnyReader(paths, default_typestore=self.typestore)
        reader.open()
        return reader

    def _prepare_topics(self, reader: AnyReader) -> None:
        """Register the bag's types in a ROS 2 type store and build ROS 1 -> CDR converters."""
        if reader.is2:
            missing = {
                name: defs
                for name, defs in reader.typestore.fielddefs.items()
                if name not in self.typestore.fielddefs
            }
            if missing:
                self.typestore.register(missing)
        cache: dict[str, object] = {}
        for conn in reader.connections:
            msgtype = STATIC_MSGTYPE_RENAMES.get(conn.msgtype, conn.msgtype)
            info = self._topics.setdefault(conn.topic, _Topic(msgtype))
            info.count += conn.msgcount
            info.latched = info.latched or _is_latched(conn.ext)
            if reader.is2 or info.to_cdr is not None:
                continue
            if msgtype not in self.typestore.fielddefs:
                types = get_types_from_msg(
                    reader.typestore.generate_msgdef(conn.msgtype, ros_version=2)[0], msgtype
                )
                types.pop("std_msgs/msg/Header", None)
                self.typestore.register(types)
            info.to_cdr = generate_message_converter(
                reader.typestore, self.typestore, conn.msgtype, msgtype, cache, src_is2=False, dst_is2=True
            )

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    # -- queries -----------------------------------------------------------------------------
    @property
    def reader(self) -> AnyReader:
        if self._reader is None:
            raise BagError(f"bag {str(self.path)!r} is not open")
        return self._reader

    @property
    def is_ros1(self) -> bool:
        return not self.reader.is2

    @property
    def start_ns(self) -> int:
        """Log time of the first message."""
        return int(self.reader.start_time)

    @property
    def end_ns(self) -> int:
        """Log time of the last message (rosbags' ``end_time`` is one past it)."""
        return int(self.reader.end_time) - 1

    def topics(self) -> list[TopicInfo]:
        """Recorded topics (ROS 2 type names), sorted by name."""
        return [
            TopicInfo(t, info.msgtype, info.count, info.latched) for t, info in sorted(self._topics.items())
        ]

    def messages(
        self,
        topics: Collection[str] | None = None,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[BagMessage]:
        """Messages in log-time order as CDR, optionally of ``topics`` only and within [start, stop)."""
        reader = self.reader
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        for conn, log_time, raw in reader.messages(connections=conns, start=start_ns, stop=stop_ns):
            info = self._topics[conn.topic]
            try:
                cdr = raw if info.to_cdr is None else info.to_cdr(raw)
            except SerdeError as err:  # a corrupt ROS 1 message: skip it, say so, go on
                self.warnings.append(f"bag {self.path}: skipped {conn.topic} message at {log_time} ns: {err}")
                continue
            yield BagMessage(conn.topic, info.msgtype, int(log_time), bytes(cdr))

    def deserialize(self, cdr: bytes, msgtype: str) -> object:
        """CDR bytes -> rosbags message object (for inspection and tests)."""
        return self.typestore.deserialize_cdr(cdr, msgtype)


def _is_latched(ext: object) -> bool:
    if isinstance(ext, ConnectionExtRosbag1):
        return bool(ext.latching)
    if isinstance(ext, ConnectionExtRosbag2):
        return any(q.durability == QosDurability.TRANSIENT_LOCAL for q in ext.offered_qos_profiles)
    return False


def _rosbag2_storage_paths_if_qos_mismatch(reader: AnyReader) -> list[Path]:
    """Storage files of a rosbag2 directory whose connections do not match its metadata, else []."""
    if not reader.is2:
        return []
    paths: list[Path] = []
    for sub in reader.readers:
        directory = sub.storage
        if not isinstance(directory, DirectoryReader):
            continue
        known = [(c.topic, c.msgtype, c.ext) for c in directory.connections]  # ext is unhashable
        stored = [(c.topic, c.msgtype, c.ext) for s in directory.storages for c in s.connections]
        if all(key in known for key in stored):
            continue
        if directory.metadata.compression_mode:
            raise BagError(
                f"bag {directory.path}: metadata.yaml QoS profiles differ from the compressed storage's; "
                "rosbags cannot match its connections"
            )
        paths.extend(Path(s.path) for s in directory.storages)
    return paths


def _describe(err: Exception) -> str:
    text = str(err)
    if "truncat" in text.lower() or "magic" in text.lower() or "footer" in text.lower():
        return f"the file is truncated or its end is damaged ({text})"
    return text


def _mcap_storages(reader: AnyReader) -> list[McapReader]:
    """The MCAP storage readers under ``reader`` (rosbag2 directories or bare ``.mcap`` files)."""
    out = []
    for sub in getattr(reader, "readers", []):
        storage = getattr(sub, "storage", None)
        out.extend(s for s in [storage, *getattr(storage, "storages", [])] if isinstance(s, McapReader))
    return out


def _chunk_skipping_messages(warnings: list[str]) -> Callable:
    """``McapReader.messages`` that skips a chunk it cannot read, with a warning naming its offset.

    The same merge of per-chunk message streams as rosbags' (``storage_mcap.msgsrc``), each stream
    guarded: a corrupt chunk ends its own stream, not the playback.
    """

    def guarded(chunk, source: Generator, path: str) -> Generator:
        try:
            yield from source
        except Exception as err:  # noqa: BLE001 - any decoding error of this chunk's bytes
            warnings.append(
                f"bag {path}: skipped a corrupted chunk at byte offset {chunk.chunk_start_offset} "
                f"({chunk.chunk_length} bytes, log times {chunk.message_start_time}.."
                f"{chunk.message_end_time} ns): {type(err).__name__}: {err}"
            )

    def messages(self: McapReader, connections, start=None, stop=None):
        if not self.chunks:  # unindexed file: rosbags' sequential scan
            yield from McapReader.messages(self, connections, start, stop)
            return
        channel_map = {conn.id: conn for conn in connections}
        sources = [
            guarded(
                x,
                msgsrc(
                    x,
                    channel_map,
                    x.message_start_time if start is None else start,
                    x.message_end_time + 1 if stop is None else stop,
                    self.bio,
                ),
                str(self.path),
            )
            for x in self.chunks
            if (start is None or start < x.message_end_time + 1)
            and (stop is None or x.message_start_time < stop)
            and any(x.channel_count.get(cid, 0) for cid in channel_map)
        ]
        for timestamp, offset, connection, data in heapq.merge(*sources):
            if offset:
                yield connection, timestamp, data

    return messages
