"""The labeler's bag access on small bags written into ``tmp_path`` (both storages)."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.rosbag2 import Writer

from clip_state_recognition.bags.bag_files import IMAGE_MSGTYPE, typestore, write_image_bag
from clip_state_recognition.errors import BagError
from clip_state_recognition.labeler.sources import index_bag_frames, read_frame_rgb
from labeler_support import encode_image

START_NS = 1_700_000_000_000_000_000


def _image(value: int) -> np.ndarray:
    image = np.zeros((24, 32, 3), np.uint8)
    image[:, :, 1] = value
    return image


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_frames_that_share_a_receive_time_are_told_apart(tmp_path, storage):
    stamps = [START_NS, START_NS + 100, START_NS + 100, START_NS + 200]
    bag = tmp_path / "bag"
    write_image_bag(bag, [(stamp, _image(40 * index), "camera")
                          for index, stamp in enumerate(stamps)], storage=storage)
    frames = index_bag_frames(bag)
    assert frames.bag_times_ns == tuple(stamps) and frames.start_ns == START_NS
    for index in range(4):
        np.testing.assert_array_equal(read_frame_rgb(frames, index), _image(40 * index))
    with pytest.raises(IndexError):
        read_frame_rgb(frames, 4)


def test_a_bag_with_several_image_topics_needs_one_named(tmp_path):
    bag = tmp_path / "two_cameras"
    store = typestore()
    writer = Writer(bag, version=Writer.VERSION_LATEST)
    writer.open()
    for offset, topic in enumerate(("/front/image_raw", "/rear/image_raw")):
        connection = writer.add_connection(topic, IMAGE_MSGTYPE, typestore=store)
        for index in range(2 + offset):
            stamp = START_NS + index * 1000
            message = encode_image(_image(index), timestamp_ns=stamp, frame_id="camera")
            writer.write(connection, stamp, store.serialize_cdr(message, IMAGE_MSGTYPE))
    writer.close()
    with pytest.raises(BagError, match="several image topics .*/front/image_raw, "
                       "/rear/image_raw.*--topic"):
        index_bag_frames(bag)
    assert index_bag_frames(bag, topic="/rear/image_raw").count == 3
    with pytest.raises(BagError, match="no topic '/side'"):
        index_bag_frames(bag, topic="/side")
