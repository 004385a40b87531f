"""Image bags written with rosbags read back as the frames that went in."""

from __future__ import annotations

import numpy as np
import pytest

from clip_state_recognition.bags import bag_files as bags
from clip_state_recognition.errors import BagError
from clip_state_recognition.core.image_decode import decode_image_message

START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 250_000_000


def _frames(count: int = 4) -> list[tuple[int, np.ndarray, str]]:
    rng = np.random.default_rng(7)
    frames = []
    for index in range(count):
        image = np.zeros((48, 64, 3), dtype=np.uint8)
        image[:, :, 0] = 40 * index
        image[10:30, 20:50] = rng.integers(0, 255, 3, dtype=np.uint8)
        frames.append((START_NS + index * PERIOD_NS, image, "camera_optical"))
    return frames


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("encoding", ["rgb8", "bgr8"])
def test_raw_images_round_trip_exactly(tmp_path, storage, encoding):
    frames = _frames()
    bag = tmp_path / "bag"
    written = bags.write_image_bag(bag, frames, topic="/camera/image_raw",
                                   encoding=encoding, storage=storage)
    assert written == len(frames)
    messages = list(bags.iter_image_messages(bag))
    assert [timestamp for timestamp, _, _ in messages] == [t for t, _, _ in frames]
    for (timestamp, topic, message), (_, rgb, frame_id) in zip(messages, frames):
        assert topic == "/camera/image_raw"
        assert message.encoding == encoding
        assert (message.height, message.width, message.step) == (48, 64, 64 * 3)
        assert message.header.frame_id == frame_id
        assert bags.header_stamp_ns(message) == timestamp
        pixels = np.asarray(message.data).reshape(48, 64, 3)
        expected = rgb if encoding == "rgb8" else rgb[:, :, ::-1]
        np.testing.assert_array_equal(pixels, expected)
        np.testing.assert_array_equal(decode_image_message(message), rgb)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_compressed_images_decode_close_to_the_original(tmp_path, storage):
    frames = _frames()
    bag = tmp_path / "bag"
    bags.write_image_bag(bag, frames, topic="/camera/image_raw/compressed", encoding="jpeg",
                         storage=storage, compressed=True, quality=95)
    topics = bags.list_image_topics(bag)
    assert [(t.name, t.msgtype, t.count) for t in topics] == [
        ("/camera/image_raw/compressed", bags.COMPRESSED_MSGTYPE, len(frames))]
    for (_, _, message), (_, rgb, _) in zip(bags.iter_image_messages(bag), frames):
        assert message.format == "rgb8; jpeg compressed bgr8"
        decoded = decode_image_message(message).astype(int)
        assert np.abs(decoded - rgb.astype(int)).mean() < 4.0


def test_png_compressed_images_are_lossless(tmp_path):
    frames = _frames(2)
    bag = tmp_path / "bag"
    bags.write_image_bag(bag, frames, encoding="png", compressed=True)
    for (_, _, message), (_, rgb, _) in zip(bags.iter_image_messages(bag), frames):
        np.testing.assert_array_equal(decode_image_message(message), rgb)


def test_bag_info_reports_time_span_and_topics(tmp_path):
    bag = tmp_path / "bag"
    bags.write_image_bag(bag, _frames(5), topic="/cam")
    info = bags.read_bag_info(bag)
    assert info.message_count == 5
    assert info.start_ns == START_NS
    assert (info.end_ns - info.start_ns) / 1e9 == pytest.approx(1.0, abs=1e-6)
    assert [topic.name for topic in info.image_topics] == ["/cam"]


def test_raw_messages_are_cdr_bytes_that_deserialise(tmp_path):
    bag = tmp_path / "bag"
    bags.write_image_bag(bag, _frames(2), topic="/cam")
    raw = list(bags.iter_raw_image_messages(bag, topic="/cam"))
    assert [item.msgtype for item in raw] == [bags.IMAGE_MSGTYPE] * 2
    message = bags.typestore().deserialize_cdr(raw[1].data, raw[1].msgtype)
    assert bags.header_stamp_ns(message) == START_NS + PERIOD_NS


def test_missing_topic_names_the_topics_there_are(tmp_path):
    bag = tmp_path / "bag"
    bags.write_image_bag(bag, _frames(1), topic="/cam")
    with pytest.raises(BagError, match=r"no topic '/other'; its topics: /cam "
                       r"\(sensor_msgs/msg/Image\); pass one of its image topics \(/cam\)"):
        list(bags.iter_image_messages(bag, topic="/other"))


def test_missing_bag_is_a_clear_error(tmp_path):
    with pytest.raises(BagError, match="does not exist"):
        list(bags.iter_image_messages(tmp_path / "absent"))


def test_existing_bag_is_never_overwritten(tmp_path):
    bag = tmp_path / "bag"
    bags.write_image_bag(bag, _frames(1))
    with pytest.raises(BagError, match="exists already"):
        bags.write_image_bag(bag, _frames(1))


def test_bad_frame_aborts_and_leaves_no_bag(tmp_path):
    bag = tmp_path / "bag"
    frames = _frames(2) + [(START_NS + 10 * PERIOD_NS, np.zeros((4, 4), np.uint8), "cam")]
    with pytest.raises(BagError, match="frame 2: expected an HxWx3 uint8 RGB array"):
        bags.write_image_bag(bag, frames)
    assert not bag.exists()


def test_unknown_storage_and_encoding_are_rejected(tmp_path):
    with pytest.raises(BagError, match="storage 'rosbag1' is unknown"):
        bags.write_image_bag(tmp_path / "a", _frames(1), storage="rosbag1")
    with pytest.raises(BagError, match="encoding 'jpeg' for sensor_msgs/Image"):
        bags.write_image_bag(tmp_path / "b", _frames(1), encoding="jpeg")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_time_range_reads_only_the_frames_received_in_it(tmp_path, storage):
    frames = _frames(6)
    bag = tmp_path / "bag"
    bags.write_image_bag(bag, frames, storage=storage)
    start, stop = START_NS + 2 * PERIOD_NS, START_NS + 4 * PERIOD_NS
    inside = list(bags.iter_image_messages(bag, start_ns=start, stop_ns=stop))
    assert [stamp for stamp, _, _ in inside] == [start, start + PERIOD_NS]
    np.testing.assert_array_equal(decode_image_message(inside[1][2]), frames[3][1])
    one = list(bags.iter_raw_image_messages(bag, start_ns=stop, stop_ns=stop + 1))
    assert [item.timestamp_ns for item in one] == [stop]
