"""Reading and writing drive bags without ROS: rosbag2 directories (metadata.yaml + MCAP) and bare
.mcap files. Written with the mcap library's writer, which stores a CRC per chunk, plus rosbag2's
metadata.yaml (so ros2 bag, rosbags, evo and Foxglove open them); read with CRCs checked, so a flipped
bit is a bad record, not a silently wrong message. Messages travel as serialized CDR bytes."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


class BagError(RuntimeError):
    """A bag that cannot be read (any further); the message says where and how much was read."""


@dataclass(frozen=True)
class BagMessage:
    topic: str
    msgtype: str        # e.g. "sensor_msgs/msg/Image"
    log_time_ns: int
    data: bytes         # CDR


class BagSource:
    """Topics and time-ordered messages of a rosbag2 directory or a bare .mcap file."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag (a rosbag2 directory or an .mcap file)")
        self.is_rosbag2 = self.path.is_dir()
        self.indexed = True     # False for an MCAP cut short (no summary): read in file order up to the damage
        self.warning: str | None = None
        if self.is_rosbag2 and not (self.path / "metadata.yaml").is_file():
            raise BagError(f"{self.path}: a rosbag2 directory needs metadata.yaml")
        try:
            self.topics, self.start_ns, self.end_ns = self._index()
        except BagError:
            raise
        except Exception as e:   # the readers raise their own exception types for broken files
            raise BagError(f"{self.path}: cannot read the bag index: {e}") from None

    def _index(self) -> tuple[dict[str, str], int, int]:
        """Topic -> message type, and the first and last log times."""
        if self.is_rosbag2:
            with Reader(self.path) as r:
                return {c.topic: c.msgtype for c in r.connections}, int(r.start_time), int(r.end_time)
        with open(self.path, "rb") as f:
            try:
                summary = make_reader(f).get_summary()
            except Exception:    # the footer is read from the end, where a cut file has arbitrary bytes
                summary = None
            if summary is None or summary.statistics is None:
                return self._scan_unindexed(f)
            topics = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
            stats = summary.statistics
            return topics, int(stats.message_start_time), int(stats.message_end_time)

    def _scan_unindexed(self, f) -> tuple[dict[str, str], int, int]:
        """Topics and log-time span of an MCAP without summary, from one pass over what is readable."""
        self.indexed = False
        topics, start, end, count, damage = {}, None, 0, 0, "none"
        f.seek(0)
        try:
            for schema, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                topics.setdefault(channel.topic, schema.name)
                start = message.log_time if start is None else min(start, message.log_time)
                end = max(end, message.log_time)
                count += 1
        except Exception as e:
            damage = f"{type(e).__name__}: {e}"
        if not count:
            raise BagError(f"{self.path}: the MCAP file has no summary and no readable message ({damage})")
        where = f"before the damage ({damage})" if damage != "none" else "(intact, written without a summary)"
        self.warning = (f"{self.path}: the MCAP file has no summary; {count} messages are readable {where}; "
                        "playing them in file order")
        return topics, start, end

    def check_topics(self, wanted: list[str]) -> None:
        missing = [t for t in wanted if t not in self.topics]
        if missing:
            raise BagError(f"{self.path}: topics {missing} are not in the bag; it has "
                           + ", ".join(f"{t} ({m})" for t, m in sorted(self.topics.items())))

    def messages(self, topics: list[str] | None = None, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[BagMessage]:
        """Messages in log-time order; BagError at the first bad record, saying how many came before."""
        topics = topics or list(self.topics)
        count = 0
        try:
            for msg in self._iter(topics, start_ns, stop_ns):
                count += 1
                yield msg
        except BagError:
            raise
        except Exception as e:
            raise BagError(f"{self.path}: bad record after {count} good messages: {type(e).__name__}: {e}") from None

    def _iter(self, topics, start_ns, stop_ns) -> Iterator[BagMessage]:
        if self.is_rosbag2:
            info = yaml.safe_load((self.path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
            if info.get("storage_identifier") != "mcap" or info.get("compression_mode"):
                # sqlite3 storage or whole-file compression: rosbags reads it (no CRCs to check)
                with Reader(self.path) as r:
                    conns = [c for c in r.connections if c.topic in topics]
                    for conn, t, raw in r.messages(connections=conns, start=start_ns, stop=stop_ns):
                        yield BagMessage(conn.topic, conn.msgtype, t, bytes(raw))
                return
            for name in info["relative_file_paths"]:       # rosbag2 splits files in time order
                yield from self._iter_mcap(self.path / name, True, topics, start_ns, stop_ns)
            return
        yield from self._iter_mcap(self.path, self.indexed, topics, start_ns, stop_ns)

    @staticmethod
    def _iter_mcap(path: Path, indexed: bool, topics, start_ns, stop_ns) -> Iterator[BagMessage]:
        with open(path, "rb") as f:
            # without an index, log-time order would load everything (and fail at the damage) before the first message
            # CRCs on: a flipped byte inside a chunk is a bad record, not a silently wrong message
            reader = make_reader(f, validate_crcs=True) if indexed else NonSeekingReader(f, validate_crcs=True)
            for schema, channel, message in reader.iter_messages(topics=topics, start_time=start_ns, end_time=stop_ns,
                                                                 log_time_order=indexed):
                yield BagMessage(channel.topic, schema.name, message.log_time, bytes(message.data))


def typestore_with(msg_dirs: list[Path] = ()):
    """The Kilted typestore plus the .msg definitions found in msg_dirs (<pkg>/msg/*.msg)."""
    ts = get_typestore(Stores.ROS2_KILTED)
    types = {}
    for d in msg_dirs:
        pkg = Path(d).parent.name
        for f in sorted(Path(d).glob("*.msg")):
            types.update(get_types_from_msg(f.read_text(), f"{pkg}/msg/{f.stem}"))
    if types:
        ts.register(types)
    return ts


@dataclass
class BagSink:
    """A rosbag2 directory of one MCAP file, written with chunk CRCs from serialized messages; close() (or the
    context) writes the summary and metadata.yaml. Schemas come from the typestore (ros2msg)."""

    path: Path
    typestore: object = None
    chunk_size: int = 1 << 20
    counts: dict[str, int] = field(default_factory=dict, init=False)
    _file: object = field(default=None, init=False)
    _writer: McapWriter | None = field(default=None, init=False)
    _channels: dict[str, tuple[int, str]] = field(default_factory=dict, init=False)
    _schemas: dict[str, int] = field(default_factory=dict, init=False)
    _span: list[int] = field(default_factory=list, init=False)     # first and last log time

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if self.path.exists():
            raise FileExistsError(f"{self.path}: already exists")
        self.typestore = self.typestore or get_typestore(Stores.ROS2_KILTED)
        self.path.mkdir(parents=True)
        self._file = open(self.mcap_path, "wb")     # noqa: SIM115 (closed in close())
        # uncompressed: the recorder writes in its callbacks; the CRC of each chunk is what catches damage
        self._writer = McapWriter(self._file, chunk_size=self.chunk_size, compression=CompressionType.NONE,
                                  enable_crcs=True, enable_data_crcs=True)
        self._writer.start(profile="ros2", library="dels3d")

    @property
    def mcap_path(self) -> Path:
        return self.path / f"{self.path.name}.mcap"

    def write(self, topic: str, msgtype: str, log_time_ns: int, data: bytes) -> None:
        if topic not in self._channels:
            if msgtype not in self._schemas:
                text, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
                self._schemas[msgtype] = self._writer.register_schema(msgtype, "ros2msg", text.encode())
            self._channels[topic] = (self._writer.register_channel(topic, "cdr", self._schemas[msgtype],
                                                                   {"offered_qos_profiles": ""}), msgtype)
            self.counts[topic] = 0
        self._writer.add_message(self._channels[topic][0], log_time_ns, bytes(data), log_time_ns,
                                 self.counts[topic])
        self.counts[topic] += 1
        self._span = [min(self._span[0], log_time_ns), max(self._span[1], log_time_ns)] if self._span \
            else [log_time_ns, log_time_ns]

    def close(self) -> None:
        if self._writer is None:
            return
        self._writer.finish()
        self._file.close()
        self._writer = None
        self.path.joinpath("metadata.yaml").write_text(yaml.safe_dump(self._metadata(), sort_keys=False))

    def _metadata(self) -> dict:
        """rosbag2's metadata.yaml (version 8), as ros2 bag and rosbags write it."""
        start, end = self._span or [0, 0]
        total = sum(self.counts.values())
        return {"rosbag2_bagfile_information": {
            "version": 8, "storage_identifier": "mcap", "duration": {"nanoseconds": end - start},
            "starting_time": {"nanoseconds_since_epoch": start}, "message_count": total,
            "topics_with_message_count": [
                {"topic_metadata": {"name": topic, "type": msgtype, "serialization_format": "cdr",
                                    "offered_qos_profiles": "",
                                    "type_description_hash": self.typestore.hash_rihs01(msgtype)},
                 "message_count": self.counts[topic]} for topic, (_, msgtype) in self._channels.items()],
            "compression_format": "", "compression_mode": "", "relative_file_paths": [self.mcap_path.name],
            "files": [{"path": self.mcap_path.name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": end - start}, "message_count": total}],
            "custom_data": None, "ros_distro": "kilted"}}

    def __enter__(self) -> BagSink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
