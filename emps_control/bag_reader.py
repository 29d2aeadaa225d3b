"""Read rosbag2 bags (MCAP) back with ``rosbags``: the one reader of the tools and the tests.

``rosbags`` is an implementation independent of our writer (:mod:`emps_control.bag`), so reading
with it cross-checks the format. :func:`read_bag` gives the deserialised messages;
:func:`read_series` gives what the offline tools compute with: per topic the log times, header
stamps and chosen fields as numpy arrays, in log-time order. The module never imports rclpy.
"""

from __future__ import annotations

import dataclasses
import numbers
import os
import pathlib
from typing import Any, Callable, Iterable, Mapping

import numpy as np
import yaml

Extractor = Callable[[Any], "Mapping[str, Any] | None"]
"""Fields of one message (name -> value), or None to leave the message out of the arrays."""


class BagReadError(ValueError):
    """A bag cannot be read, or lacks a topic the caller needs; the message is for the user."""


@dataclasses.dataclass(frozen=True)
class Series:
    """One topic's messages as arrays, in log-time order.

    ``log_time_ns`` and ``stamp_ns`` (header stamp, or ``clock`` of a ``rosgraph_msgs/Clock``;
    0 without one) hold one entry per message the extractor kept, ``fields`` one array per
    field it returned; ``count`` is every message of the topic, kept or not.
    """

    topic: str
    log_time_ns: np.ndarray
    stamp_ns: np.ndarray
    fields: dict[str, np.ndarray]
    count: int

    def __len__(self) -> int:
        """Messages kept."""
        return self.log_time_ns.size

    def __getitem__(self, field: str) -> np.ndarray:
        """One field's array."""
        return self.fields[field]

    @property
    def stamp_s(self) -> np.ndarray:
        """Stamps in s, computed as ``sec + 1e-9 * nanosec`` of the message (bit for bit)."""
        sec, nanosec = np.divmod(self.stamp_ns, 1_000_000_000)
        return sec + 1e-9 * nanosec

    @property
    def log_time_s(self) -> np.ndarray:
        """Log times in s."""
        return 1e-9 * self.log_time_ns


def read_metadata(path: str | os.PathLike) -> dict:
    """Return the ``rosbag2_bagfile_information`` of a bag directory's ``metadata.yaml``."""
    with open(pathlib.Path(path) / "metadata.yaml", encoding="utf-8") as handle:
        return yaml.safe_load(handle)["rosbag2_bagfile_information"]


def _open(path: str | os.PathLike):
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    try:
        reader = AnyReader([pathlib.Path(path)],
                           default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    except (AnyReaderError, FileNotFoundError) as error:
        raise BagReadError(f"{path}: not a readable bag ({error})") from error
    return reader


def _resolve(path, topics_in_bag: set[str], name: str) -> str | None:
    """Return the bag's topic for a name: ``/name`` exactly, else the one ending in ``/name``.

    An absolute name matches only itself; a relative one that fits several namespaced topics
    is an error rather than a silent merge.
    """
    absolute = name if name.startswith("/") else "/" + name
    if absolute in topics_in_bag or name.startswith("/"):
        return absolute if absolute in topics_in_bag else None
    fits = sorted(t for t in topics_in_bag if t.rstrip("/").rsplit("/", 1)[-1] == name)
    if len(fits) > 1:
        raise BagReadError(f"{path}: topic '{name}' is ambiguous, the bag has {', '.join(fits)}")
    return fits[0] if fits else None


def _read(path, names: Iterable[str] | None) -> tuple[dict[str, str], dict[str, list]]:
    """Resolve names to the bag's topics and read those topics' messages in log-time order."""
    reader = _open(path)
    try:
        in_bag = {c.topic for c in reader.connections}
        if names is None:
            resolved = {topic: topic for topic in in_bag}
        else:
            resolved = {name: _resolve(path, in_bag, name) for name in names}
            resolved = {name: topic for name, topic in resolved.items() if topic}
        # in the bag's order of topics (the recorder's), as the messages
        order = {topic: i for i, topic in enumerate(dict.fromkeys(c.topic
                                                                   for c in reader.connections))}
        resolved = dict(sorted(resolved.items(), key=lambda item: order[item[1]]))
        connections = [c for c in reader.connections if c.topic in resolved.values()]
        messages: dict[str, list[tuple[int, Any]]] = {c.topic: [] for c in connections}
        # rosbags reads every topic for an empty selection: select nothing by not reading
        for connection, timestamp, raw in reader.messages(connections=connections) \
                if connections else ():
            messages[connection.topic].append(
                (timestamp, reader.deserialize(raw, connection.msgtype)))
    finally:
        reader.close()
    return resolved, messages


def read_bag(
    path: str | os.PathLike, topics: Iterable[str] | None = None
) -> dict[str, list[tuple[int, Any]]]:
    """Read a bag's messages: ``{topic: [(log_time_ns, msg)]}`` in log-time order.

    Messages are deserialised with the Jazzy typestore (types in the bag it lacks are added from
    the bag's definitions). ``topics`` selects by name (see :func:`_resolve`; keys are the bag's
    names); names the bag lacks are left out. Every selected topic of the bag is a key, also
    without messages.
    """
    return _read(path, topics)[1]


def stamp_ns(msg: Any) -> int:
    """Return the header stamp (or ``clock`` of a Clock) in ns; 0 when the message has none."""
    stamp = msg.header.stamp if hasattr(msg, "header") else getattr(msg, "clock", None)
    return 0 if stamp is None else stamp.sec * 1_000_000_000 + stamp.nanosec


def _column(values: list) -> np.ndarray:
    if all(isinstance(v, numbers.Real) for v in values):
        return np.asarray(values, dtype=float)
    column = np.empty(len(values), dtype=object)
    column[:] = values
    return column


def read_series(
    path: str | os.PathLike,
    extractors: Mapping[str, Extractor],
    *,
    required: bool = True,
) -> dict[str, Series]:
    """Read the named topics (keys as given, resolved as :func:`read_bag`) into :class:`Series`.

    Each topic's extractor turns one message into its fields. A topic the bag lacks is a
    :class:`BagReadError` naming it, or (``required=False``) absent from the result.
    """
    resolved, messages = _read(path, extractors)
    missing = [name for name in extractors if name not in resolved]
    if missing and required:
        raise BagReadError(f"{path}: no topic '{missing[0]}' in the bag")
    result = {}
    for name, topic in resolved.items():
        log_times, stamps, rows = [], [], []
        for log_time, msg in messages[topic]:
            row = extractors[name](msg)
            if row is None:
                continue
            log_times.append(log_time)
            stamps.append(stamp_ns(msg))
            rows.append(row)
        keys = list(rows[0]) if rows else []
        result[name] = Series(
            topic=topic,
            log_time_ns=np.asarray(log_times, dtype=np.int64),
            stamp_ns=np.asarray(stamps, dtype=np.int64),
            fields={key: _column([row[key] for row in rows]) for key in keys},
            count=len(messages[topic]),
        )
    return result


def recorded_samples(path: str | os.PathLike, period_ns: int,
                     topics: Iterable[str] | None = None) -> dict[str, set[int]]:
    """Per topic, the sample indices its messages in the bag carry (stamp over ``period_ns``).

    The stamp is the header stamp, or ``clock`` of a ``rosgraph_msgs/Clock``; topics without
    one give an empty set.
    """
    samples = {}
    for topic, messages in read_bag(path, topics).items():
        samples[topic] = {stamp_ns(msg) // period_ns for _, msg in messages
                          if hasattr(msg, "header") or hasattr(msg, "clock")}
    return samples
