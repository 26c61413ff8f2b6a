"""rosbag2 bags without ROS: write and read them with `rosbags`, and turn a recorded situation topic
back into offline situation data.

Bags are real rosbag2 folders (metadata.yaml, version 9, and one .mcap file) that `ros2 bag info/play`
and mcap's own readers accept. Messages are CDR bytes typed by the ROS 2 Jazzy typestore of rosbags, the
same bytes rclpy sends, so the recorder node writes what it receives without deserialising it.

A situation topic follows the contract (msgs_doc/contract.yaml): `sensor_msgs/msg/JointState` with the
channel names in `name`, the values in `position`, the step stamp in `header.stamp` and the episode tag
("ep3") in `header.frame_id`; the `episode` topic (`std_msgs/msg/String`) carries JSON begin/end events.
`read_situations` splits the messages into episodes by tag (or, for an untagged feed, by the stamps of
the episode events) and checks every message; nothing is repaired, padded or cut silently.
"""
from __future__ import annotations

import math
import os
import shutil
import struct
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable, Iterator, NamedTuple, Sequence

import numpy as np
import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from cogol_ros.deploy.contract import (NS_PER_S, ContractError, by_name, episode_event, ns_to_stamp, parse_episode_event,
                                stamp_to_ns)
from cogol_ros.data import SituationData, SituationDataError, save
from cogol_ros.data.checks import check_values
from cogol_ros.envs import get_spec, resolve_env

PathLike = str | os.PathLike
JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
NS = NS_PER_S


@lru_cache(maxsize=1)
def typestore():
    """The rosbags typestore of ROS 2 Jazzy (common_interfaces), shared read-only by writers."""
    return get_typestore(Stores.ROS2_JAZZY)


def qos_profile(reliability: str = "reliable", durability: str = "volatile", depth: int = 10,
                history: str = "keep_last", deadline_ns: int = 0, lifespan_ns: int = 0,
                liveliness: str = "automatic", liveliness_lease_ns: int = 0,
                avoid_ros_namespace_conventions: bool = False) -> Qos:
    """A QoS profile as rosbag2 metadata stores it, from policy names ("reliable", "transient_local", ...)
    as rclpy's enums spell them (`ReliabilityPolicy.RELIABLE.name.lower()`) and durations in nanoseconds."""
    def enum(cls, name: str):
        try:
            return cls[name.upper()]
        except KeyError:
            raise ValueError(f"unknown {cls.__name__} {name!r}; known: {[m.name.lower() for m in cls]}") from None

    def span(ns: int) -> QosTime:
        sec, nsec = ns_to_stamp(ns)
        return QosTime(sec, nsec)

    return Qos(enum(QosHistory, history), int(depth), enum(QosReliability, reliability),
               enum(QosDurability, durability), span(deadline_ns), span(lifespan_ns),
               enum(QosLiveliness, liveliness), span(liveliness_lease_ns), bool(avoid_ros_namespace_conventions))


CHUNK_BYTES = 32 * 1024
"""A chunk of messages (MCAP) goes to disk once it holds this many bytes, and at each `flush`: what a write
error can lose of what was handed to the bag before it."""
RESERVE_BYTES = 64 * 1024
"""Space a bag keeps allocated (a file in its folder) for closing itself: freed when it closes, or when a write
fails (a full disk), so that the MCAP summary or footer and metadata.yaml still fit."""
RESERVE_NAME = ".close_reserve"
CLOSE_MARGIN = 16 * 1024
"""After a write error, chunks still in memory are written into the freed reserve only up to this much short
of a full disk: the footer and metadata.yaml must fit after them."""
_MAGIC = b"\x89MCAP0\r\n"
_DATA_END_AND_FOOTER = struct.pack("<BQI", 0x0F, 4, 0) + struct.pack("<BQQQI", 0x02, 20, 0, 0, 0) + _MAGIC
"""DataEnd, then a footer without a summary (readers scan the file): how a bag cut short by an error ends."""


class BagWriteError(OSError):
    """Writing a bag failed (a full disk, an I/O error); the bag was closed with what had reached the disk."""


class BagTopic(NamedTuple):
    """A topic of a bag being written (what `BagWriter.add_topic` returns, for `write_connection`)."""

    name: str
    msgtype: str
    channel: int
    qos: tuple


class _Records:
    """The MCAP file as the mcap writer's stream: its writes are kept in memory and go to the file in `commit`,
    and only as whole writes (each one or more whole records), so a failed write is cut back to a record end."""

    def __init__(self, path: Path):
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self.buf = bytearray()
        self.committed = 0
        """Bytes written to the file."""
        self.whole = 0
        """The end of the last whole record in the file."""
        self.ends: list[int] = []
        """End offsets of the buffered writes."""
        self.chunk_ends: list[int] = []
        """End offset of each chunk record (mcap writes a chunk as one write)."""

    def write(self, data) -> int:
        self.buf += data
        end = self.committed + len(self.buf)
        self.ends.append(end)
        if data[:1] == b"\x06":
            self.chunk_ends.append(end)
        return len(data)

    def tell(self) -> int:
        return self.committed + len(self.buf)

    def flush(self) -> None:
        """The mcap writer's flush does nothing: what reaches the file, and when, is `commit`'s."""

    def commit(self, limit: int | None = None) -> None:
        """Write the buffered writes to the file (with `limit`: those ending at or before it). An OSError
        leaves `committed` at what did reach the file."""
        upto = len(self.buf) if limit is None else max([0] + [e - self.committed for e in self.ends if e <= limit])
        data, done = bytes(self.buf[:upto]), 0
        try:
            while done < upto:
                done += os.write(self.fd, data[done:] if done else data)
        finally:
            del self.buf[:done]
            self.committed += done
            self.whole = max([self.whole] + [e for e in self.ends if e <= self.committed])
            self.ends = [e for e in self.ends if e > self.committed]

    def cut(self, limit: int | None = None) -> None:
        """Truncate the file to its last whole record (at most `limit`) and forget the buffer."""
        keep = self.whole if limit is None else min(self.whole, limit)
        os.ftruncate(self.fd, keep)
        self.committed = self.whole = keep
        self.buf, self.ends = bytearray(), []
        self.chunk_ends = [e for e in self.chunk_ends if e <= keep]

    def append(self, data: bytes) -> None:
        """Write `data` at the end of the file now (the footer of a bag cut short)."""
        os.lseek(self.fd, self.committed, os.SEEK_SET)
        done = 0
        while done < len(data):
            done += os.write(self.fd, data[done:])
        self.committed = self.whole = self.committed + len(data)

    def close(self) -> None:
        os.close(self.fd)


class BagWriter:
    """A rosbag2 bag being written (MCAP storage, chunked, metadata version 9). Never overwrites: an existing
    path is refused before anything is created. `close` writes the MCAP summary and metadata.yaml; a bag that
    is not closed has neither, so owners close it in `finally` (and on SIGINT/SIGTERM, see sim_node.recorder).

    Messages go to disk a chunk (`CHUNK_BYTES`) at a time and at each `flush`. A write that fails (a full disk)
    raises `BagWriteError` once, after the bag has been closed with every chunk that reached the disk: cut back
    to the last whole record, ended with a footer, metadata.yaml written, in the space kept for that
    (`RESERVE_BYTES`), so rosbags and mcap read it. `kept` and `dropped` count each topic's messages it holds
    and lost; later writes are dropped (counted; `write` returns False)."""

    def __init__(self, path: PathLike):
        from mcap.writer import CompressionType, Writer as McapWriter

        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"bag path {self.path} exists already; a bag is never overwritten: "
                                  "choose a new path or remove the old bag")
        self.path.mkdir(parents=True)
        self._reserve = self.path / RESERVE_NAME
        try:
            with open(self._reserve, "xb") as f:
                if hasattr(os, "posix_fallocate"):
                    os.posix_fallocate(f.fileno(), 0, RESERVE_BYTES)
                else:  # macOS: blocks written are blocks allocated
                    f.write(bytes(RESERVE_BYTES))
        except OSError as e:
            shutil.rmtree(self.path, ignore_errors=True)
            raise BagWriteError(e.errno, f"cannot start bag {self.path}: {e.strerror} (a bag needs "
                                         f"{RESERVE_BYTES // 1024} kB free to be sure it can close)") from None
        self._file = _Records(self.path / f"{self.path.name}.mcap")
        self._mcap = McapWriter(self._file, chunk_size=CHUNK_BYTES, compression=CompressionType.NONE)
        self._mcap.start(profile="ros2", library="cogol-ros")
        self._file.commit()  # the header: from now on the buffer holds only whole chunks
        self.connections: dict[str, BagTopic] = {}
        """Connection of each topic, in the order they were added."""
        self._schemas: dict[str, int] = {}
        self._written: dict[str, int] = {}
        self.kept: dict[str, int] = {}
        """Messages of each topic in chunks on disk (after `close`: what the bag holds)."""
        self.dropped: dict[str, int] = {}
        """Messages of each topic lost to a write error (not on disk when it came, or written after it)."""
        self._unsealed: list[tuple[str, int]] = []  # (topic, log time) not yet in a chunk record
        self._sealed: list[tuple[int, list[tuple[str, int]]]] = []  # (chunk end, its messages) not yet on disk
        self._t_range = [2**63 - 1, 0]
        self.closed = False
        self.error: OSError | None = None
        """The write error that closed the bag early, or None."""

    # -- writing -------------------------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, qos: Sequence[Qos] = ()) -> BagTopic:
        """Register `topic` with its type ("pkg/msg/Name", known to the Jazzy typestore) and offered QoS."""
        if topic in self.connections:
            raise ValueError(f"topic {topic} is in the bag already")
        if msgtype not in typestore().types:
            raise ValueError(f"message type {msgtype!r} of {topic} is unknown to the rosbags ROS 2 Jazzy typestore")
        if msgtype not in self._schemas:
            msgdef, _ = typestore().generate_msgdef(msgtype, ros_version=2)
            encoding = "ros2idl" if msgdef.startswith("=" * 80 + "\nIDL: ") else "ros2msg"
            self._schemas[msgtype] = self._mcap.register_schema(msgtype, encoding, msgdef.encode())
        offered = yaml.safe_dump(dump_qos_v9(list(qos)), default_flow_style=False).strip()  # as rosbag2 stores it
        channel = self._mcap.register_channel(topic, "cdr", self._schemas[msgtype], {"offered_qos_profiles": offered})
        conn = self.connections[topic] = BagTopic(topic, msgtype, channel, tuple(qos))
        for counts in (self._written, self.kept, self.dropped):
            counts[topic] = 0
        return conn

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> bool:
        """Append the CDR bytes of one message of `topic` at `timestamp_ns` (the bag's log time). False when
        the bag was closed by a write error (the message is counted as dropped); raises BagWriteError on the
        write that fails."""
        return self.write_connection(self.connections[topic], timestamp_ns, data)

    def write_connection(self, conn: BagTopic, timestamp_ns: int, data: bytes | memoryview) -> bool:
        """`write` for a caller that keeps the connection (skips the topic lookup on a hot path)."""
        if self.closed:
            if self.error is None:
                raise ValueError(f"bag {self.path} is closed")
            self.dropped[conn.name] += 1
            return False
        t = int(timestamp_ns)
        self._mcap.add_message(conn.channel, t, bytes(data), t)
        self._written[conn.name] += 1
        self._unsealed.append((conn.name, t))
        if self._file.buf:  # the chunk was full: to disk with it
            self._commit()
        return True

    def flush(self) -> None:
        """Put every message so far on disk (the chunk in progress closes): what a crash or a full disk later
        cannot lose. Raises BagWriteError like `write`."""
        if not self.closed and self._unsealed:
            self._mcap.flush()
            self._commit()

    def count(self, topic: str) -> int:
        """Messages written on `topic` so far (after a write error: those the bag kept)."""
        return self.kept.get(topic, 0) if self.error is not None else self._written.get(topic, 0)

    @property
    def messages_kept(self) -> int:
        return sum(self.kept.values())

    @property
    def messages_dropped(self) -> int:
        return sum(self.dropped.values())

    def close(self) -> None:
        """Finalise the MCAP file (summary) and write metadata.yaml (idempotent); BagWriteError if that fails,
        after closing the bag with what reached the disk."""
        if self.closed:
            return
        self._mcap.flush()
        self._seal()
        data_end = self._file.tell()
        self._mcap.finish()
        self._reserve.unlink(missing_ok=True)  # room for the summary and metadata.yaml
        self._commit(data_end=data_end)
        self._write_metadata()
        self._file.close()
        self.closed = True

    def discard(self) -> None:
        """Remove a bag that never got a message (its owner failed to start): no empty folder is left behind."""
        if any(self._written.values()):
            raise ValueError(f"bag {self.path} holds messages; close it instead")
        if not self.closed:
            self._file.close()
            self.closed = True
        shutil.rmtree(self.path, ignore_errors=True)

    def _seal(self) -> None:
        """Messages not yet in a chunk record are in the last one written (mcap closes a chunk right after the
        message that filled it, and on flush)."""
        chunks = self._file.chunk_ends
        if self._unsealed and chunks and (not self._sealed or chunks[-1] > self._sealed[-1][0]):
            self._sealed.append((chunks[-1], self._unsealed))
            self._unsealed = []

    def _on_disk(self) -> None:
        while self._sealed and self._sealed[0][0] <= self._file.committed:
            for topic, t in self._sealed.pop(0)[1]:
                self.kept[topic] += 1
                self._t_range = [min(self._t_range[0], t), max(self._t_range[1], t)]

    def _commit(self, data_end: int | None = None) -> None:
        self._seal()
        try:
            self._file.commit()
        except OSError as e:
            self._fail(e, data_end)
        self._on_disk()

    def _fail(self, e: OSError, data_end: int | None) -> None:
        """A write failed: free the reserve, write the buffered chunks that fit, cut the file back to its last
        whole record (no further than the data's end), close it with a footer and metadata.yaml, drop the rest."""
        self.error = e
        self._reserve.unlink(missing_ok=True)
        if data_end is None:  # the chunk in progress too (close finished it already)
            self._mcap.flush()
            self._seal()
        try:
            st = os.statvfs(self.path)
            self._file.commit(limit=min(data_end or 2**63, self._file.committed
                                        + max(0, st.f_bavail * st.f_frsize - CLOSE_MARGIN)))
        except OSError:
            pass
        self._file.cut(data_end)
        self._on_disk()
        for topic, _ in [m for _, msgs in self._sealed for m in msgs] + self._unsealed:
            self.dropped[topic] += 1
        self._sealed, self._unsealed = [], []
        self.closed = True
        what = f"closed it with the {self.messages_kept} messages that had reached the disk"
        try:
            self._file.append(_DATA_END_AND_FOOTER)
            self._write_metadata()
        except OSError as e2:
            what = f"and could not close it ({e2.strerror}): it is not readable"
        finally:
            self._file.close()
        raise BagWriteError(e.errno, f"writing bag {self.path} failed ({e.strerror}); {what}, "
                                     f"{self.messages_dropped} dropped") from e

    def _write_metadata(self) -> None:
        """metadata.yaml (rosbag2 version 9) of the messages the bag holds."""
        count = self.messages_kept if self.error is not None else sum(self._written.values())
        if self.error is None:
            self.kept = dict(self._written)
        start, end = self._t_range if count else (0, 0)
        mcap_name = self._file.path.name
        topics = [{"topic_metadata": {"name": c.name, "type": c.msgtype, "serialization_format": "cdr",
                                      "offered_qos_profiles": dump_qos_v9(list(c.qos)),
                                      "type_description_hash": typestore().hash_rihs01(c.msgtype)},
                   "message_count": self.kept[c.name]} for c in self.connections.values()]
        info = {"version": 9, "storage_identifier": "mcap", "relative_file_paths": [mcap_name],
                "duration": {"nanoseconds": max(0, end - start)}, "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": count, "topics_with_message_count": topics, "compression_format": "",
                "compression_mode": "", "files": [{"path": mcap_name, "starting_time": {"nanoseconds_since_epoch": start},
                                                  "duration": {"nanoseconds": max(0, end - start)},
                                                  "message_count": count}],
                "custom_data": None, "ros_distro": "jazzy"}
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, default_flow_style=False, sort_keys=False))
        tmp.replace(self.path / "metadata.yaml")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()  # a bag cut short by an error is still a valid bag of what was written


# -- reading ---------------------------------------------------------------------------------------

class BagMessage(NamedTuple):
    """One message of a bag: topic, type name, log time (ns) and the message (or its CDR bytes if raw)."""

    topic: str
    msgtype: str
    timestamp: int
    msg: Any


def _open_reader(path: PathLike) -> Reader:
    try:
        reader = Reader(Path(path))
        reader.open()
    except FileNotFoundError:
        raise ValueError(f"{path}: no such bag") from None
    except Exception as e:  # rosbags' ReaderError and storage errors: a bag we cannot read
        raise ValueError(f"{path}: not a readable rosbag2 bag ({e})") from None
    return reader


def bag_topics(path: PathLike) -> dict[str, tuple[str, int]]:
    """{topic: (message type, message count)} of a bag."""
    reader = _open_reader(path)
    try:
        return {t: (info.msgtype, info.msgcount) for t, info in reader.topics.items()}
    finally:
        reader.close()


def resolve_topic(available: Iterable[str], topic: str) -> str | None:
    """The bag topic meant by `topic`: the exact name, else "/" + name, else the one topic ending in
    "/" + name (a recording under a namespace). None if there is none; ValueError if several match."""
    available = list(available)
    for candidate in (topic, "/" + topic.lstrip("/")):
        if candidate in available:
            return candidate
    matches = [t for t in available if t.endswith("/" + topic.lstrip("/"))]
    if len(matches) > 1:
        raise ValueError(f"topic {topic!r} is ambiguous in the bag: {', '.join(sorted(matches))}")
    return matches[0] if matches else None


def iter_messages(path: PathLike, topics: Sequence[str] | None = None, raw: bool = False) -> Iterator[BagMessage]:
    """The messages of `topics` (all when None; names resolved as in `resolve_topic`) in log-time order,
    deserialised with the Jazzy typestore (types it lacks are taken from the bag's own definitions)."""
    reader = _open_reader(path)
    try:
        wanted = list(reader.topics) if topics is None else [_require_topic_in(reader.topics, path, t) for t in topics]
        conns = [c for c in reader.connections if c.topic in wanted]
        store = get_typestore(Stores.ROS2_JAZZY)  # a fresh store: registering the bag's types mutates it
        for c in conns:
            if c.msgtype not in store.types and c.msgdef.data:
                store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        for conn, timestamp, data in reader.messages(connections=conns):
            yield BagMessage(conn.topic, conn.msgtype, timestamp,
                             bytes(data) if raw else store.deserialize_cdr(data, conn.msgtype))
    finally:
        reader.close()


# -- situation data --------------------------------------------------------------------------------

@dataclass
class _Episode:
    tag: str
    first: int
    """Index of its first situation message (for error messages)."""
    values: list[np.ndarray]
    stamps: list[int]


def _episode_events(path: PathLike, topic: str | None) -> dict[str, dict[str, dict]]:
    """{tag: {"begin": event, "end": event}} from the episode topic (empty when there is none); each event
    gets "stamp_ns", its [sec, nanosec] stamp in nanoseconds."""
    events: dict[str, dict[str, dict]] = {}
    if topic is None:
        return events
    for i, m in enumerate(iter_messages(path, [topic])):
        try:
            ev = parse_episode_event(m.msg.data)
            stamp = ev.get("stamp")
            if not (isinstance(stamp, list) and len(stamp) == 2 and all(type(v) is int and v >= 0 for v in stamp)):
                raise ContractError(f"episode: stamp must be [sec, nanosec], got {stamp!r}")
        except ContractError as e:
            raise SituationDataError(f"{topic} message {i}: {e}", path) from None
        ev["stamp_ns"] = stamp_to_ns(stamp[0], stamp[1])
        kept = events.setdefault(str(ev["episode"]), {})
        if ev["event"] in kept and kept[ev["event"]] != ev:
            raise SituationDataError(f"{topic} message {i}: a second, different {ev['event']} event for episode "
                                     f"{ev['episode']!r}", path)
        kept[ev["event"]] = ev
    return events


def _is_complete(ep: _Episode, events: dict[str, dict], path: PathLike) -> bool:
    """Whether the recording holds all of `ep`: its begin and end events are there and its first and last
    messages carry their stamps. An episode whose ends are there but whose count is not the end event's
    `steps` lost messages in between: that is an error, never a reason to drop it quietly."""
    begin, end = events.get("begin"), events.get("end")
    if begin is None or end is None or ep.stamps[0] != begin["stamp_ns"] or ep.stamps[-1] != end["stamp_ns"]:
        return False
    steps = end.get("steps")
    if steps is not None and steps != len(ep.values):
        raise SituationDataError(f"episode {ep.tag!r} (from message {ep.first}) has {len(ep.values)} situation "
                                 f"messages but its end event counts {steps} steps: messages were lost in the "
                                 "recording", path)
    return True


def read_situations(bag_path: PathLike, topic: str = "situation", *, env: str | None = None,
                    env_kwargs: dict | None = None, expected_channels: Sequence[str] | None = None,
                    episode_topic: str | None = "episode", complete_only: bool = False) -> SituationData:
    """Offline situation data from a recorded situation topic: one sequence per episode.

    Episodes are the runs of messages with the same `header.frame_id` tag (a tag that comes back after
    another one is an error); an untagged feed (every frame_id empty) is one sequence. The events on
    `episode_topic` (looked up beside `topic`, in its namespace) tell which episodes the recording holds
    whole: begin and end events present, first and last stamps equal to theirs. An episode with both ends
    but fewer or more messages than its end event's `steps` lost messages: an error. `complete_only` keeps
    only whole episodes (a recording started or stopped mid-episode); either way all kept episodes must
    have the same number of steps. Channels: `expected_channels`, else the spec of `env` (with
    `env_kwargs`), else the first message's names; every message must name exactly these, in any order.
    z comes from the begin events when every kept episode has one. Stamps must increase within an
    episode; values must be finite and within the ranges the env declares (`cogol_ros.data.checks`: demand
    >= 0, calendars on the unit circle and advancing). Raises `SituationDataError` naming the bag and the message.
    """
    if env is not None:
        env, env_kwargs = resolve_env(env, env_kwargs)  # the old spelling: inventory, model=lost_sales
    if expected_channels is None and env is not None:
        expected_channels = get_spec(env, **(env_kwargs or {})).situation_names
    expected = None if expected_channels is None else tuple(expected_channels)
    try:
        topics = bag_topics(bag_path)
        resolved = _require_topic_in(topics, bag_path, topic)
    except ValueError as e:
        raise SituationDataError(str(e)) from None
    if topics[resolved][0] != JOINT_STATE:
        raise SituationDataError(f"topic {resolved} has type {topics[resolved][0]}, a situation topic is {JOINT_STATE}",
                                 bag_path)
    ev_topic = _sibling_topic(topics, resolved, episode_topic)
    if ev_topic is not None and topics[ev_topic][0] != STRING:
        raise SituationDataError(f"episode topic {ev_topic} has type {topics[ev_topic][0]}, expected {STRING}", bag_path)
    events = _episode_events(bag_path, ev_topic)
    if complete_only and not events:
        raise SituationDataError(f"complete_only needs episode events, but the bag has no {episode_topic!r} topic "
                                 f"beside {resolved} (or it is empty)", bag_path)

    episodes: list[_Episode] = []
    seen: set[str] = set()
    for i, m in enumerate(iter_messages(bag_path, [resolved])):
        h = m.msg.header
        tag, stamp = h.frame_id, stamp_to_ns(h.stamp.sec, h.stamp.nanosec)
        where = f"{resolved} message {i} (episode {tag!r}, stamp {h.stamp.sec}.{h.stamp.nanosec:09d})"
        if episodes and bool(tag) != bool(episodes[0].tag):
            raise SituationDataError(f"{where}: some messages carry an episode tag in header.frame_id and some do "
                                     "not; a situation topic is tagged or untagged throughout", bag_path)
        names = [str(n) for n in m.msg.name]
        try:
            values = by_name(expected if expected is not None else names, names, m.msg.position, "situation")
        except ContractError as e:
            raise SituationDataError(f"{where}: {e}", bag_path) from None
        if expected is None:
            expected = tuple(names)
        if not episodes or episodes[-1].tag != tag:
            if tag in seen:
                raise SituationDataError(f"{where}: episode {tag!r} comes back after another episode; the messages "
                                         "of an episode must be contiguous", bag_path)
            seen.add(tag)
            episodes.append(_Episode(tag, i, [], []))
        ep = episodes[-1]
        if ep.stamps and stamp <= ep.stamps[-1]:
            raise SituationDataError(f"{where}: stamp does not increase within the episode (previous "
                                     f"{ep.stamps[-1]} ns)", bag_path)
        ep.values.append(values)
        ep.stamps.append(stamp)
    if not episodes:
        raise SituationDataError(f"topic {resolved} has no messages", bag_path)
    complete = [_is_complete(e, events.get(e.tag, {}), bag_path) for e in episodes]
    if complete_only:
        episodes = [e for e, whole in zip(episodes, complete) if whole]
        if not episodes:
            raise SituationDataError(f"no episode of {resolved} is whole in the recording (begin and end events "
                                     "with the stamps of its first and last messages)", bag_path)
    lengths = {e.tag: len(e.values) for e in episodes}
    if len(set(lengths.values())) > 1:
        raise SituationDataError(f"episodes of {resolved} have different lengths ({_summary(lengths)}); all must "
                                 "have the same length (complete_only=True drops episodes cut by the recording)",
                                 bag_path)
    z = [events.get(e.tag, {}).get("begin", {}).get("z") for e in episodes]
    z_arr = None
    if all(isinstance(v, list) and v for v in z) and len({len(v) for v in z}) == 1:
        z_arr = np.asarray(z, dtype=np.float64)
    try:
        data = SituationData(np.stack([np.stack(e.values) for e in episodes]), expected, z_arr, env)
    except ValueError as e:
        raise SituationDataError(str(e), bag_path) from None

    def locate(i: int, t: int | None) -> tuple[None, str]:
        e = episodes[i]
        if t is None:
            return None, f"{resolved} episode {e.tag!r} (messages {e.first}-{e.first + len(e.values) - 1})"
        sec, nsec = ns_to_stamp(e.stamps[t])
        return None, f"{resolved} message {e.first + t} (episode {e.tag!r}, stamp {sec}.{nsec:09d})"

    check_values(data, bag_path, locate)  # the ranges the env declares (cogol_ros.data.checks)
    return data


def _require_topic_in(topics: Iterable[str], path: PathLike, topic: str) -> str:
    topics = list(topics)
    resolved = resolve_topic(topics, topic)
    if resolved is None:
        raise ValueError(f"{path}: no topic {topic!r} in the bag; topics: {', '.join(sorted(topics)) or 'none'}")
    return resolved


def _sibling_topic(topics: dict, resolved: str, name: str | None) -> str | None:
    """`name` in the namespace of `resolved` (or as given when absolute); None if the bag lacks it."""
    if name is None:
        return None
    candidate = name if name.startswith("/") else resolved.rsplit("/", 1)[0] + "/" + name
    return candidate if candidate in topics else None


def _summary(lengths: dict[str, int], limit: int = 6) -> str:
    items = [f"{t or '<untagged>'}: {n}" for t, n in lengths.items()]
    return ", ".join(items[:limit]) + (f", ... ({len(items)} episodes)" if len(items) > limit else "")


def joint_state_cdr(names: Sequence[str], position: Sequence[float], stamp_ns: int, frame_id: str = "") -> memoryview:
    """CDR bytes of a sensor_msgs/msg/JointState with `name`, `position` and a header (no ROS needed)."""
    store = typestore()
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    sec, nanosec = ns_to_stamp(stamp_ns)
    msg = store.types[JOINT_STATE](header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id),
                                   name=list(names), position=np.asarray(position, dtype=np.float64),
                                   velocity=np.zeros(0), effort=np.zeros(0))
    return store.serialize_cdr(msg, JOINT_STATE)


def string_cdr(data: str) -> memoryview:
    """CDR bytes of a std_msgs/msg/String."""
    store = typestore()
    return store.serialize_cdr(store.types[STRING](data=data), STRING)


def write_situations_bag(path: PathLike, data: SituationData, topic: str = "/situation", *,
                         episode_topic: str | None = "/episode", dt: float | None = None, start_ns: int = 0,
                         tag_prefix: str = "ep") -> None:
    """A bag of `data` as the sim publishes it: sequence i is episode f"{tag_prefix}{i}", one JointState per
    step stamped start_ns + k * dt (k counts steps over all episodes; dt defaults to the env's step, else 1 s),
    framed by begin/end events (with z when known) on `episode_topic` (None: no events). Log time = stamp."""
    if dt is None:
        dt = get_spec(data.env).dt if data.env is not None else 1.0
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    dt_ns = round(dt * NS)
    if dt_ns < 1 or int(start_ns) < 0:
        raise ValueError(f"need dt >= 1 ns and start_ns >= 0, got dt={dt}, start_ns={start_ns}")
    control = qos_profile("reliable", "volatile", 10)
    with BagWriter(path) as bag:
        bag.add_topic(topic, JOINT_STATE, [control])
        if episode_topic is not None:
            bag.add_topic(episode_topic, STRING, [qos_profile("reliable", "transient_local", 10)])
        k = 0
        for i, seq in enumerate(data.sequences.tolist()):
            tag = f"{tag_prefix}{i}"
            first, last = int(start_ns) + k * dt_ns, int(start_ns) + (k + len(seq) - 1) * dt_ns
            if episode_topic is not None:
                z = {} if data.z is None else {"z": data.z[i].tolist()}
                bag.write(episode_topic, first, string_cdr(episode_event("begin", tag, ns_to_stamp(first), **z)))
            for c in seq:
                stamp = int(start_ns) + k * dt_ns
                bag.write(topic, stamp, joint_state_cdr(data.channel_names, c, stamp, tag))
                k += 1
            if episode_topic is not None:
                bag.write(episode_topic, last, string_cdr(episode_event("end", tag, ns_to_stamp(last), steps=len(seq))))


def situations_from_bag(bag: PathLike, topic: str = "situation", env: str | None = None,
                        env_kwargs: dict | None = None, out: PathLike | None = None,
                        complete_only: bool = False) -> SituationData:
    """`cogol situations from-bag`: read the situation topic of `bag` (see `read_situations`) and, when `out`
    is given, save it (.npz or .csv by suffix)."""
    data = read_situations(bag, topic, env=env, env_kwargs=env_kwargs, complete_only=complete_only)
    if out is not None:
        save(data, out)
    return data
