"""Write rosbag2 bags (MCAP storage) without rosbag2, for the recorder and the offline tools.

There is no rosbag2 in the wheel-based ROS install, so :class:`BagWriter` writes what
``ros2 bag record -s mcap`` writes on Jazzy: a bag directory ``<name>/`` with ``<name>_0.mcap``
(profile ``ros2``, schemas ``ros2msg`` with the concatenated message definition, channels ``cdr``
with ``offered_qos_profiles`` / ``topic_type_hash`` metadata, a ``rosbag2`` metadata record) and a
version 9 ``metadata.yaml``. :mod:`emps_control.bag_reader` reads them back with ``rosbags``,
an implementation independent of ours, so tests cross-check the format. The module never imports
rclpy; QoS profiles are taken by duck typing (rclpy ``QoSProfile`` objects or rosbag2 dicts).
"""

from __future__ import annotations

import json
import os
import pathlib
import re
import struct
import sys
import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Iterable, Mapping

import yaml
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

ROSBAG2_VERSION = 9
STORAGE_IDENTIFIER = "mcap"
DEFAULT_CHUNK_SIZE = 256 * 1024
DEFAULT_MIN_FREE_BYTES = 16 * 1024 * 1024
LIBRARY = "emps_control.bag"

_DELIMITER = "=" * 80 + "\n"
# rosbag2_cpp LocalMessageDefinitionSource: field types of .msg files, #include of .idl files.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_IDL_INCLUDE = re.compile(r"(?:^|\n)#include\s+(?:\"|<)([a-zA-Z0-9_/]+)\.idl(?:\"|>)")
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string "
    "wstring".split()
)
_STAMPED_FIRST_FIELDS = frozenset({"std_msgs/Header", "builtin_interfaces/Time"})
_INFINITE_NS = 9223372036854775807
_COMPRESSION = {
    "none": CompressionType.NONE,
    "lz4": CompressionType.LZ4,
    "zstd": CompressionType.ZSTD,
}


class BagError(RuntimeError):
    """A bag cannot be created or written; the message is meant for the user."""


def _split_type(type_name: str) -> tuple[str, str, str]:
    parts = type_name.strip("/").split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise BagError(f"message type {type_name!r} is not of the form pkg/msg/Name")


def share_dir(package: str) -> pathlib.Path:
    """Return ``share/<package>``: ament index prefixes first, then the interpreter's prefix.

    The wheel install has no ``AMENT_PREFIX_PATH``, but puts the interface files under
    ``sys.prefix/share``, so that is the fallback.
    """
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in [*prefixes, sys.prefix]:
        candidate = pathlib.Path(prefix) / "share" / package
        if candidate.is_dir():
            return candidate
    raise BagError(f"package {package!r} not found (no share/{package} in the prefixes)")


@lru_cache(maxsize=None)
def message_definition(type_name: str) -> tuple[str, str]:
    """Return ``(encoding, text)`` of the full definition as rosbag2 stores it in the schema.

    Same algorithm as rosbag2's ``LocalMessageDefinitionSource``: the ``.msg`` text followed by
    each dependency (depth first, sorted, once) behind an ``=====``/``MSG: pkg/Name`` delimiter;
    falls back to ``.idl`` (encoding ``ros2idl``) when there is no ``.msg`` file.
    """
    seen: set[str] = set()

    def load(name: str, ext: str) -> tuple[str, str]:
        pkg, sub, msg = _split_type(name)
        path = share_dir(pkg) / sub / f"{msg}.{ext}"
        try:
            return path.read_text(encoding="utf-8"), pkg
        except FileNotFoundError:
            raise FileNotFoundError(name) from None

    def dependencies(text: str, pkg: str, ext: str) -> list[str]:
        if ext == "idl":
            return sorted(set(_IDL_INCLUDE.findall(text)))
        deps = set()
        for field_type in _MSG_FIELD_TYPE.findall(text):
            if field_type in _PRIMITIVES:
                continue
            deps.add(field_type if "/" in field_type else f"{pkg}/{field_type}")
        return sorted(deps)

    def append(name: str, ext: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f"message definition of {type_name} nests too deeply")
        text, pkg = load(name, ext)
        for dep in dependencies(text, pkg, ext):
            if dep not in seen:
                seen.add(dep)
                label = "IDL" if ext == "idl" else "MSG"
                text += "\n" + _DELIMITER + f"{label}: {dep}\n" + append(dep, ext, depth - 1)
        return text

    try:
        return "ros2msg", append(type_name, "msg", 50)
    except FileNotFoundError:
        seen.clear()
    try:
        return "ros2idl", _DELIMITER + f"IDL: {type_name}\n" + append(type_name, "idl", 50)
    except FileNotFoundError as exc:
        raise BagError(f"no .msg or .idl definition found for {exc}") from None


def type_description_hash(type_name: str) -> str:
    """Return the ``RIHS01_...`` hash of a type from its generated ``.json`` description."""
    pkg, sub, msg = _split_type(type_name)
    path = share_dir(pkg) / sub / f"{msg}.json"
    try:
        hashes = json.loads(path.read_text(encoding="utf-8"))["type_hashes"]
    except (OSError, ValueError, KeyError):
        return ""
    wanted = f"{pkg}/{sub}/{msg}"
    for entry in hashes:
        if entry.get("type_name") == wanted:
            return entry.get("hash_string", "")
    return ""


def _duration_dict(value: Any) -> dict:
    if isinstance(value, Mapping):
        return {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
    nanoseconds = int(getattr(value, "nanoseconds", value))
    if nanoseconds >= _INFINITE_NS:
        nanoseconds = _INFINITE_NS
    return {"sec": nanoseconds // 1_000_000_000, "nsec": nanoseconds % 1_000_000_000}


def _policy_name(value: Any) -> str:
    if isinstance(value, str):
        return value.lower()
    name = getattr(value, "name", None)
    if not isinstance(name, str):
        raise BagError(f"QoS policy {value!r} has no name")
    return name.lower()


def qos_profile_dict(qos: Any) -> dict:
    """Return a QoS profile as the rosbag2 version 9 mapping (policy names, ``sec``/``nsec``).

    ``qos`` is an rclpy ``QoSProfile`` (as ``get_publishers_info_by_topic`` reports it: discovered
    profiles have ``history: unknown``, ``depth: 0``) or such a mapping already.
    """
    get = qos.get if isinstance(qos, Mapping) else lambda key: getattr(qos, key)
    return {
        "history": _policy_name(get("history")),
        "depth": int(get("depth")),
        "reliability": _policy_name(get("reliability")),
        "durability": _policy_name(get("durability")),
        "deadline": _duration_dict(get("deadline")),
        "lifespan": _duration_dict(get("lifespan")),
        "liveliness": _policy_name(get("liveliness")),
        "liveliness_lease_duration": _duration_dict(get("liveliness_lease_duration")),
        "avoid_ros_namespace_conventions": bool(get("avoid_ros_namespace_conventions")),
    }


def qos_profiles_yaml(profiles: Iterable[Any]) -> str:
    """Serialise QoS profiles to the YAML string rosbag2 stores in the MCAP channel metadata."""
    dicts = [qos_profile_dict(p) for p in profiles]
    if not dicts:
        return ""
    return yaml.safe_dump(dicts, sort_keys=False, default_flow_style=False)


def _first_field_type(definition: str) -> str | None:
    root = definition.split(_DELIMITER, 1)[0]
    for line in root.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        field_type, _, rest = line.partition(" ")
        if "=" in rest:  # a constant
            continue
        return field_type
    return None


def cdr_stamp_ns(data: bytes) -> int | None:
    """Return the time at the start of a CDR message (a Header's or Clock's stamp), or None.

    Only meaningful for types whose first field is ``std_msgs/Header`` or
    ``builtin_interfaces/Time``; a zero stamp counts as missing.
    """
    if len(data) < 12:
        return None
    kind = data[1]
    if kind in (0x01, 0x03, 0x07, 0x09, 0x0B):
        sec, nanosec = struct.unpack_from("<iI", data, 4)
    elif kind in (0x00, 0x02, 0x06, 0x08, 0x0A):
        sec, nanosec = struct.unpack_from(">iI", data, 4)
    else:
        return None
    stamp = sec * 1_000_000_000 + nanosec
    return stamp if stamp > 0 else None


class _UnbufferedFile:
    """Write-through file for the MCAP writer, so every finished chunk reaches the OS at once.

    Deliberately not an ``io.RawIOBase``: the MCAP writer would wrap that in a buffer.
    """

    def __init__(self, path: pathlib.Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._position = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
        self._position += len(data)
        return len(data)

    def tell(self) -> int:
        return self._position

    def flush(self) -> None:
        """Nothing is buffered here."""

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class BagTopic:
    """One recorded topic: what ``metadata.yaml`` lists for it, and its MCAP channel."""

    name: str
    type: str
    offered_qos_profiles: list
    type_description_hash: str
    serialization_format: str
    channel_id: int
    stamped: bool
    message_count: int = 0


class BagWriter:
    """Write a rosbag2 bag directory with one MCAP file, as Jazzy's ``ros2 bag record -s mcap``.

    The directory must not exist. Creation checks free space and does a test write so that an
    unwritable target fails here with a :class:`BagError`, not mid-run. Chunks go straight to the
    OS when full (or on :meth:`flush`), so after a crash the file up to the last chunk is readable
    by scanning; :meth:`close` writes the MCAP summary and ``metadata.yaml``.

    Write the bytes as received (raw subscriptions) or from ``rosbags``' ``serialize_cdr``:
    ``rclpy.serialization.serialize_message`` may append up to 8 junk bytes after the CDR data
    (seen with Fast DDS for float64 arrays), which ``rosbags`` rejects as a size mismatch.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "none",
        min_free_bytes: int = DEFAULT_MIN_FREE_BYTES,
        ros_distro: str | None = None,
    ):
        self.path = pathlib.Path(path)
        if compression not in _COMPRESSION:
            raise BagError(f"compression must be one of {sorted(_COMPRESSION)}, "
                           f"not {compression!r}")
        if chunk_size <= 0:
            raise BagError(f"chunk_size must be positive, not {chunk_size}")
        self.compression = compression
        self.ros_distro = ros_distro or os.environ.get("ROS_DISTRO") or "jazzy"
        self.mcap_path = self.path / f"{self.path.name}_0.mcap"
        self.metadata_path = self.path / "metadata.yaml"
        self.topics: dict[str, BagTopic] = {}
        # metadata.yaml's custom_data (string -> string, as rosbag2): e.g. the recorder's report
        self.custom_data: dict[str, str] = {}
        self.closed = False
        self._schemas: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._file: _UnbufferedFile | None = None
        self._create(min_free_bytes, chunk_size)

    def _create(self, min_free_bytes: int, chunk_size: int) -> None:
        if self.path.exists() or self.path.is_symlink():
            raise BagError(f"output directory {self.path} exists already; rosbag2 bags are never "
                           "overwritten, choose a new one")
        try:
            self.path.mkdir(parents=True)
        except OSError as exc:
            raise BagError(f"cannot create bag directory {self.path}: {exc.strerror or exc}") \
                from None
        try:
            stat = os.statvfs(self.path)
            free = stat.f_bavail * stat.f_frsize
            if free < min_free_bytes:
                raise BagError(f"only {free / 2**20:.1f} MiB free on the file system of "
                               f"{self.path}; need at least {min_free_bytes / 2**20:.1f} MiB")
            probe = self.path / ".write_test"
            with open(probe, "wb") as handle:
                handle.write(b"\0" * min(chunk_size, 1 << 20))
                handle.flush()
                os.fsync(handle.fileno())
            probe.unlink()
            self._file = _UnbufferedFile(self.mcap_path)
            self._mcap = McapWriter(
                self._file,
                chunk_size=chunk_size,
                compression=_COMPRESSION[self.compression],
                index_types=IndexType.ALL,
                repeat_channels=True,
                repeat_schemas=True,
            )
            self._mcap.start(profile="ros2", library=LIBRARY)
            self._file.fsync()
        except BagError:
            self._remove_partial()
            raise
        except OSError as exc:
            self._remove_partial()
            raise BagError(f"cannot write to bag directory {self.path}: {exc.strerror or exc}") \
                from None

    def _remove_partial(self) -> None:
        if self._file is not None:
            self._file.close()
        for child in self.path.iterdir() if self.path.is_dir() else ():
            child.unlink(missing_ok=True)
        try:
            self.path.rmdir()
        except OSError:
            pass

    @property
    def message_count(self) -> int:
        """Messages written so far, all topics."""
        return sum(t.message_count for t in self.topics.values())

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return {name: t.message_count for name, t in self.topics.items()}

    def add_topic(
        self,
        name: str,
        type_name: str,
        *,
        offered_qos_profiles: Iterable[Any] = (),
        type_hash: str | None = None,
        serialization_format: str = "cdr",
    ) -> BagTopic:
        """Register a topic (fully qualified name, ``pkg/msg/Type``) before writing to it.

        ``offered_qos_profiles`` are the publishers' QoS (rclpy profiles or rosbag2 mappings);
        ``type_hash`` defaults to the hash in the type's ``.json`` description.
        """
        self._check_open()
        if name in self.topics:
            raise BagError(f"topic {name} is already in the bag")
        profiles = [qos_profile_dict(p) for p in offered_qos_profiles]
        type_hash = type_hash or type_description_hash(type_name)
        try:
            schema_id = self._schemas.get(type_name)
            if schema_id is None:
                encoding, text = message_definition(type_name)
                schema_id = self._mcap.register_schema(type_name, encoding, text.encode())
                self._schemas[type_name] = schema_id
            channel_id = self._mcap.register_channel(
                topic=name,
                message_encoding=serialization_format,
                schema_id=schema_id,
                metadata={
                    "offered_qos_profiles": qos_profiles_yaml(profiles),
                    "topic_type_hash": type_hash,
                },
            )
        except OSError as exc:
            raise BagError(f"writing {self.mcap_path} failed: {exc.strerror or exc}") from None
        stamped = _first_field_type(message_definition(type_name)[1]) in _STAMPED_FIRST_FIELDS
        topic = BagTopic(name, type_name, profiles, type_hash, serialization_format, channel_id,
                         stamped)
        self.topics[name] = topic
        return topic

    def write(
        self,
        topic: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Append one serialised message; ``publish_time_ns`` defaults to its stamp or log time."""
        self._check_open()
        entry = self.topics.get(topic)
        if entry is None:
            raise BagError(f"topic {topic} was not added to the bag")
        if publish_time_ns is None:
            publish_time_ns = (cdr_stamp_ns(data) if entry.stamped else None) or log_time_ns
        try:
            self._mcap.add_message(entry.channel_id, log_time_ns, bytes(data), publish_time_ns,
                                   sequence)
        except OSError as exc:
            raise BagError(f"writing {self.mcap_path} failed: {exc.strerror or exc}") from None
        entry.message_count += 1
        if self._start_ns is None or log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if self._end_ns is None or log_time_ns > self._end_ns:
            self._end_ns = log_time_ns

    def flush(self) -> None:
        """Close the chunk in progress and hand it to the OS (crash safety, costs a bit of size)."""
        self._check_open()
        try:
            self._mcap.flush()
        except OSError as exc:
            raise BagError(f"writing {self.mcap_path} failed: {exc.strerror or exc}") from None

    def metadata(self) -> dict:
        """Return the ``rosbag2_bagfile_information`` mapping for the messages so far."""
        start = self._start_ns or 0
        duration = (self._end_ns - start) if self._end_ns is not None else 0
        count = self.message_count
        return {
            "version": ROSBAG2_VERSION,
            "storage_identifier": STORAGE_IDENTIFIER,
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type,
                        "serialization_format": t.serialization_format,
                        "offered_qos_profiles": t.offered_qos_profiles,
                        "type_description_hash": t.type_description_hash,
                    },
                    "message_count": t.message_count,
                }
                for t in self.topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.mcap_path.name],
            "files": [
                {
                    "path": self.mcap_path.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": self.ros_distro,
        }

    def close(self) -> dict:
        """Finish the MCAP file (summary, footer) and write ``metadata.yaml``; idempotent.

        Returns the bag information written to ``metadata.yaml``.
        """
        info = self.metadata()
        if self.closed:
            return info
        self.closed = True
        text = yaml.safe_dump(info, sort_keys=False, default_flow_style=False)
        try:
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": text})
            self._mcap.finish()
            assert self._file is not None
            self._file.fsync()
            self._file.close()
            tmp = self.metadata_path.with_suffix(".yaml.tmp")
            with open(tmp, "w", encoding="utf-8") as handle:
                yaml.safe_dump({"rosbag2_bagfile_information": info}, handle, sort_keys=False,
                               default_flow_style=False)
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(tmp, self.metadata_path)
        except OSError as exc:
            if self._file is not None:
                self._file.close()
            raise BagError(f"finalising bag {self.path} failed: {exc.strerror or exc}") from None
        return info

    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f"bag {self.path} is closed")

    def __enter__(self) -> BagWriter:
        """Use as a context manager that closes the bag."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Close the bag, also when the block raised."""
        self.close()


def default_bag_path(root: str | os.PathLike = "bags") -> pathlib.Path:
    """Return ``<root>/<YYYY_MM_DD-HH_MM_SS>``, the recorder's default bag directory."""
    return pathlib.Path(root) / time.strftime("%Y_%m_%d-%H_%M_%S")
