"""Reading and writing image rosbag2 files (``mcap``, ``sqlite3``) with ``rosbags`` and the
ROS 2 Jazzy type store, without ROS; errors are ``BagError``."""

from __future__ import annotations

import shutil
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

from clip_state_recognition.errors import BagError, ImageDecodeError
from clip_state_recognition.bags.image_encode import encode_compressed_fields, encode_image_fields
from clip_state_recognition.core.image_decode import SUPPORTED_ENCODINGS, SUPPORTED_FORMATS

IMAGE_MSGTYPE = "sensor_msgs/msg/Image"
COMPRESSED_MSGTYPE = "sensor_msgs/msg/CompressedImage"
IMAGE_MSGTYPES = (IMAGE_MSGTYPE, COMPRESSED_MSGTYPE)
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
DEFAULT_TOPIC = "/camera/image_raw"
JPEG_QUALITY = 90


@dataclass(frozen=True)
class ImageTopic:
    """An image topic of a bag: its name, message type and message count."""

    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class BagInfo:
    """A bag's first and last receive times (ns), message count, image topics (by name) and
    every topic's message type."""

    path: Path
    start_ns: int
    end_ns: int
    message_count: int
    image_topics: tuple[ImageTopic, ...]
    topics: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class RawImageMessage:
    """One serialised image message: receive time (ns), topic, type and CDR bytes."""

    timestamp_ns: int
    topic: str
    msgtype: str
    data: bytes


@lru_cache(maxsize=1)
def typestore() -> Any:
    """The rosbags type store of ROS 2 Jazzy (created once)."""
    return get_typestore(Stores.ROS2_JAZZY)


def _open_reader(path: Path) -> Reader:
    if not path.exists():
        raise BagError(f"bag '{path}' does not exist; give the folder that holds "
                       "metadata.yaml (or an .mcap / .db3 file)")
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, FileNotFoundError, OSError) as err:
        raise BagError(f"bag '{path}' cannot be opened as a rosbag2: {err}") from err
    return reader


def _image_topics(reader: Reader) -> tuple[ImageTopic, ...]:
    topics = (ImageTopic(name, info.msgtype, info.msgcount)
              for name, info in reader.topics.items() if info.msgtype in IMAGE_MSGTYPES)
    return tuple(sorted(topics, key=lambda topic: topic.name))


def _topic_types(reader: Reader) -> dict[str, str]:
    return {name: str(info.msgtype) for name, info in sorted(reader.topics.items())}


def read_bag_info(path: str | Path) -> BagInfo:
    """Read a bag's time span and topics (``path``: the folder, or its storage file)."""
    bag = Path(path)
    reader = _open_reader(bag)
    try:
        return BagInfo(bag, reader.start_time if reader.message_count else 0,
                       reader.end_time if reader.message_count else 0,
                       reader.message_count, _image_topics(reader), _topic_types(reader))
    finally:
        reader.close()


def list_image_topics(path: str | Path) -> list[ImageTopic]:
    """The image topics of a bag, sorted by name."""
    return list(read_bag_info(path).image_topics)


def missing_image_topic_error(bag: str | Path, topics: Mapping[str, str], *,
                              wanted: Sequence[str] = ()) -> BagError:
    """The error for a bag whose ``topics`` (name to type) lack ``wanted`` (empty: any image)."""
    listing = ", ".join(f"{name} ({msgtype})" for name, msgtype in sorted(topics.items()))
    there = f"its topics: {listing or 'none'}"
    images = [name for name, msgtype in sorted(topics.items()) if msgtype in IMAGE_MSGTYPES]
    if not wanted:
        return BagError(f"bag '{bag}' has no image topic (sensor_msgs/msg/Image or "
                        f"CompressedImage); {there}; record the camera's image topic")
    missing = [name for name in wanted if name not in images]
    not_images = [name for name in missing if name in topics]
    what = (f"topic '{not_images[0]}' holds {topics[not_images[0]]}, not an image type"
            if not_images else f"no topic {', '.join(repr(name) for name in missing)}")
    hint = (f"pass one of its image topics ({', '.join(images)}) with --topic" if images
            else "record the camera's image topic")
    return BagError(f"bag '{bag}': {what}; {there}; {hint}")


def _select_connections(reader: Reader, bag: Path, topic: str | None) -> list[Any]:
    available = {item.name for item in _image_topics(reader)}
    names = available if topic is None else {topic}
    if not names or not names <= available:  # no image topic, or not the one asked for
        raise missing_image_topic_error(bag, _topic_types(reader),
                                        wanted=sorted(names - available))
    return [connection for connection in reader.connections if connection.topic in names]


def choose_image_topic(info: BagInfo, topic: str | None) -> str:
    """The one image topic to read: ``topic``, or the bag's only image topic."""
    names = [item.name for item in info.image_topics]
    if topic is not None:
        if topic not in names:
            raise missing_image_topic_error(info.path, info.topics, wanted=[topic])
        return topic
    if not names:
        raise missing_image_topic_error(info.path, info.topics)
    if len(names) > 1:
        raise BagError(f"bag '{info.path}' has several image topics ({', '.join(names)}); "
                       "choose one with --topic")
    return names[0]


def iter_raw_image_messages(path: str | Path, *, topic: str | None = None,
                            start_ns: int | None = None,
                            stop_ns: int | None = None) -> Iterator[RawImageMessage]:
    """Yield image messages on ``topic`` (``None``: all) received in ``[start_ns, stop_ns)``."""
    bag = Path(path)
    reader = _open_reader(bag)
    try:
        connections = _select_connections(reader, bag, topic)
        # rosbags < 0.11 skips the mcap chunk that ends exactly at ``start``: ask from one
        # nanosecond earlier and keep only what the window holds.
        reader_start = None if start_ns is None else start_ns - 1
        for connection, timestamp, data in reader.messages(connections=connections,
                                                           start=reader_start, stop=stop_ns):
            if start_ns is not None and timestamp < start_ns:
                continue
            yield RawImageMessage(timestamp, connection.topic, connection.msgtype, bytes(data))
    except ReaderError as err:
        raise BagError(f"bag '{bag}' is corrupt or truncated: {err}") from err
    finally:
        reader.close()


def iter_image_messages(path: str | Path, *, topic: str | None = None, start_ns: int | None = None,
                        stop_ns: int | None = None) -> Iterator[tuple[int, str, Any]]:
    """Yield ``(timestamp_ns, topic, message)``: :func:`iter_raw_image_messages` deserialised."""
    store = typestore()
    for raw in iter_raw_image_messages(path, topic=topic, start_ns=start_ns, stop_ns=stop_ns):
        try:
            message = store.deserialize_cdr(raw.data, raw.msgtype)
        except Exception as err:  # rosbags raises plain errors on corrupt CDR
            raise BagError(f"bag '{path}': a {raw.msgtype} message on '{raw.topic}' at "
                           f"{raw.timestamp_ns} ns does not deserialise: {err}") from err
        yield raw.timestamp_ns, raw.topic, message


def header_stamp_ns(message: Any) -> int:
    """A message header's stamp in nanoseconds."""
    return int(message.header.stamp.sec) * 1_000_000_000 + int(message.header.stamp.nanosec)


def _image_fields(rgb: np.ndarray, index: int, encoding: str, *, compressed: bool = False,
                  quality: int = JPEG_QUALITY) -> dict[str, Any]:
    array = np.asarray(rgb)
    if array.dtype != np.uint8 or array.ndim != 3 or array.shape[2] != 3:
        raise BagError(f"frame {index}: expected an HxWx3 uint8 RGB array, got "
                       f"{array.dtype} {array.shape}")
    try:
        if compressed:
            return encode_compressed_fields(array, encoding, quality=quality)
        return encode_image_fields(array, encoding)
    except ImageDecodeError as err:
        kind = "CompressedImage" if compressed else "Image"
        raise BagError(f"cannot write a sensor_msgs/{kind}: {err}") from err


def _image_message(msgtype: str, fields: dict[str, Any], timestamp_ns: int, frame_id: str) -> Any:
    types = typestore().types
    stamp = types["builtin_interfaces/msg/Time"](sec=timestamp_ns // 1_000_000_000,
                                                 nanosec=timestamp_ns % 1_000_000_000)
    header = types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)
    data = np.frombuffer(fields["data"], dtype=np.uint8)
    return types[msgtype](header=header, **{**fields, "data": data})


def write_image_bag(path: str | Path, frames: Iterable[tuple[int, np.ndarray, str]], *,
                    topic: str = DEFAULT_TOPIC, encoding: str = "rgb8", storage: str = "mcap",
                    compressed: bool = False, quality: int = JPEG_QUALITY) -> int:
    """Write ``(timestamp_ns, rgb, frame_id)`` frames in time order as a new bag's image topic;
    returns the count. ``encoding``: a ``SUPPORTED_ENCODINGS``, or jpeg/png with ``compressed``."""
    bag = Path(path)
    if storage not in STORAGES:
        raise BagError(f"storage '{storage}' is unknown; use one of {', '.join(STORAGES)}")
    if compressed and encoding not in SUPPORTED_FORMATS:
        raise BagError(f"encoding '{encoding}' with compressed=True: use one of "
                       f"{', '.join(SUPPORTED_FORMATS)}")
    if not compressed and encoding not in SUPPORTED_ENCODINGS:
        raise BagError(f"encoding '{encoding}' for sensor_msgs/Image: use one of "
                       f"{', '.join(SUPPORTED_ENCODINGS)} (or compressed=True for jpeg/png)")
    if bag.exists():
        raise BagError(f"bag '{bag}' exists already; remove it or choose another path")
    bag.parent.mkdir(parents=True, exist_ok=True)
    msgtype = COMPRESSED_MSGTYPE if compressed else IMAGE_MSGTYPE
    store = typestore()
    count, previous = 0, -1
    try:
        writer = Writer(bag, version=Writer.VERSION_LATEST, storage_plugin=STORAGES[storage])
        writer.open()
    except WriterError as err:
        raise BagError(f"bag '{bag}' cannot be created: {err}") from err
    try:
        connection = writer.add_connection(topic, msgtype, typestore=store)
        for index, (timestamp_ns, rgb, frame_id) in enumerate(frames):
            timestamp_ns = int(timestamp_ns)
            if timestamp_ns < previous:
                raise BagError(f"frame {index}: timestamp {timestamp_ns} ns is earlier than "
                               f"the previous frame's {previous} ns")
            previous = timestamp_ns
            fields = _image_fields(rgb, index, encoding, compressed=compressed, quality=quality)
            message = _image_message(msgtype, fields, timestamp_ns, frame_id)
            writer.write(connection, timestamp_ns, store.serialize_cdr(message, msgtype))
            count += 1
        writer.close()
    except BaseException as err:
        try:  # stop the half-written bag (``abort`` where rosbags has it), then remove it
            getattr(writer, "abort", writer.close)()
        except Exception:
            pass
        shutil.rmtree(bag, ignore_errors=True)
        if isinstance(err, WriterError):
            raise BagError(f"bag '{bag}' could not be written: {err}") from err
        raise
    return count
