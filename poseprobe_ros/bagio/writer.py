"""Writing rosbag2-compatible MCAP files (the capture-bag format and `output.mcap`).

Convention: header profile `ros2`; one `ros2msg` schema per type holding the `.msg`
text with its dependencies (rosbag2 layout, see `schemas.py`); message encoding
`cdr`; channel metadata `offered_qos_profiles` (rosbag2 YAML) and
`topic_type_hash` where the installed wheels know it; a `rosbag2` metadata record
with `serialized_metadata` written on close. Times are integer nanoseconds.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from mcap import __version__ as mcap_version
from mcap.writer import CompressionType, Writer
from mcap_ros2._dynamic import serialize_dynamic

from msg_conventions.fields import to_plain
from msg_conventions.qos import QosSpec, offered_qos_profiles_yaml, qos_spec
from poseprobe_ros.core.errors import BagError, MessageConversionError

from .schemas import concatenated_definition, full_type_name, type_hash

LIBRARY = f"poseprobe_ros bagio (mcap {mcap_version})"
ROSBAG2_VERSION = 9
ROS_DISTRO = "jazzy"

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


@dataclass
class _Topic:
    channel_id: int
    msgtype: str
    qos: QosSpec
    count: int = 0


class BagWriter:
    """Context manager writing one rosbag2-compatible MCAP file (or a rosbag2 directory).

    Args:
        path: the `.mcap` file to write; with `directory=True`, a folder that receives
            `<folder name>_0.mcap` and the `metadata.yaml` that `ros2 bag` writes.
        compression: chunk compression, "zstd" (default), "lz4" or "none".
        chunk_size: target uncompressed chunk size in bytes.
        directory: write a rosbag2 directory instead of a bare file.

    Example:
        with BagWriter("out.mcap") as bag:
            bag.write("/chatter", "std_msgs/msg/String", {"data": "hi"}, log_time_ns=1)
    """

    def __init__(
        self,
        path: str | os.PathLike,
        compression: str = "zstd",
        chunk_size: int = 1024 * 1024,
        directory: bool = False,
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, got {compression!r}")
        path = Path(path)
        self.directory = path if directory else None
        if directory:
            path.mkdir(parents=True, exist_ok=True)
            self.path = path / f"{path.name}_0.mcap"
        else:
            self.path = path
        self._stream = open(self.path, "wb")
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._writer.start(profile="ros2", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._encoders: dict[str, Any] = {}
        self._topics: dict[str, _Topic] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._count = 0
        self._closed = False

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _schema_id(self, msgtype: str) -> int:
        if msgtype not in self._schemas:
            data = concatenated_definition(msgtype).encode("utf-8")
            self._schemas[msgtype] = self._writer.register_schema(name=msgtype, encoding="ros2msg", data=data)
            self._encoders[msgtype] = serialize_dynamic(msgtype, data.decode("utf-8"))[msgtype]
        return self._schemas[msgtype]

    def _topic(self, topic: str, msgtype: str, qos: str | QosSpec) -> _Topic:
        entry = self._topics.get(topic)
        if entry is not None:
            if entry.msgtype != msgtype:
                raise BagError(f"topic {topic}: already written as {entry.msgtype}, got {msgtype}")
            return entry
        spec = qos_spec(qos)
        metadata = {"offered_qos_profiles": offered_qos_profiles_yaml(spec)}
        digest = type_hash(msgtype)
        if digest:
            metadata["topic_type_hash"] = digest
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schema_id(msgtype), metadata=metadata
        )
        entry = self._topics[topic] = _Topic(channel_id, msgtype, spec)
        return entry

    def encode(self, msgtype: str, message: Any) -> bytes:
        """CDR bytes of `message` (any message-like object or plain dict) as type `msgtype`."""
        msgtype = full_type_name(msgtype)
        self._schema_id(msgtype)
        try:
            return self._encoders[msgtype](to_plain(message))
        except (ValueError, TypeError, KeyError, AttributeError, NotImplementedError) as exc:
            raise MessageConversionError(f"cannot encode a {msgtype}: {exc}") from None

    def write(
        self,
        topic: str,
        msgtype: str,
        message: Any,
        log_time_ns: int,
        qos: str | QosSpec = "reliable",
        publish_time_ns: int | None = None,
    ) -> None:
        """Append one message.

        Args:
            topic: topic name, e.g. "/camera/image_raw".
            msgtype: "pkg/msg/Type" (or "pkg/Type").
            message: a message-like object / plain dict with the ROS field names, or CDR `bytes`.
            log_time_ns: receive time in integer nanoseconds.
            qos: "reliable", "sensor_data", "transient_local" (latched), "results" or a QosSpec.
            publish_time_ns: send time; defaults to `log_time_ns`.
        """
        if self._closed:
            raise BagError(f"{self.path}: writer already closed")
        msgtype = full_type_name(msgtype)
        entry = self._topic(topic, msgtype, qos)
        if isinstance(message, (bytes, bytearray, memoryview)):
            data = bytes(message)
            if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
                raise MessageConversionError(f"topic {topic}: bytes are not CDR (no encapsulation header)")
        else:
            try:
                data = self._encoders[msgtype](to_plain(message))
            except (ValueError, TypeError, KeyError, AttributeError, NotImplementedError) as exc:
                raise MessageConversionError(f"topic {topic}: cannot encode a {msgtype}: {exc}") from None
        log_time_ns = int(log_time_ns)
        self._writer.add_message(
            channel_id=entry.channel_id,
            log_time=log_time_ns,
            publish_time=int(publish_time_ns if publish_time_ns is not None else log_time_ns),
            data=data,
            sequence=entry.count,
        )
        entry.count += 1
        self._count += 1
        self._start_ns = log_time_ns if self._start_ns is None else min(self._start_ns, log_time_ns)
        self._end_ns = log_time_ns if self._end_ns is None else max(self._end_ns, log_time_ns)

    def bagfile_information(self) -> dict:
        """The rosbag2 `BagMetadata` (as written to `serialized_metadata` and `metadata.yaml`)."""
        start = self._start_ns or 0
        duration = (self._end_ns - start) if self._end_ns is not None else 0
        topics = []
        for name, entry in self._topics.items():
            qos_list = yaml.safe_load(offered_qos_profiles_yaml(entry.qos))
            topics.append(
                {
                    "topic_metadata": {
                        "name": name,
                        "type": entry.msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": qos_list,
                        "type_description_hash": type_hash(entry.msgtype) or "",
                    },
                    "message_count": entry.count,
                }
            )
        return {
            "rosbag2_bagfile_information": {
                "version": ROSBAG2_VERSION,
                "storage_identifier": "mcap",
                "duration": {"nanoseconds": duration},
                "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": self._count,
                "topics_with_message_count": topics,
                "compression_format": "",
                "compression_mode": "",
                "relative_file_paths": [self.path.name],
                "files": [
                    {
                        "path": self.path.name,
                        "starting_time": {"nanoseconds_since_epoch": start},
                        "duration": {"nanoseconds": duration},
                        "message_count": self._count,
                    }
                ],
                "custom_data": None,
                "ros_distro": ROS_DISTRO,
            }
        }

    def close(self) -> None:
        """Write the rosbag2 metadata record, the summary and (for a directory) metadata.yaml."""
        if self._closed:
            return
        self._closed = True
        text = yaml.safe_dump(self.bagfile_information(), sort_keys=False, default_flow_style=False)
        try:
            self._writer.add_metadata("rosbag2", {"serialized_metadata": text})
            self._writer.finish()
        finally:
            self._stream.close()
        if self.directory is not None:
            (self.directory / "metadata.yaml").write_text(text, encoding="utf-8")
