"""The pulled image subscription: the executor leaves it alone, the taker gets the newest;
serialized images read in place as rclpy reads them."""

from __future__ import annotations

import time

from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image
from std_msgs.msg import Int32

from clip_state_recognition.core.image_decode import SerializedImage, read_serialized_image
from clip_state_recognition.ros.frame_source import PulledSubscription, serialized_image
from clip_state_recognition.core.runtime_stats import SequenceGaps

NEWEST_ONLY = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE)


def test_a_busy_taker_gets_only_the_newest_message_and_can_count_the_rest(ros_helper):
    topic = "/test_pulled/numbers"
    publisher = ros_helper.node.create_publisher(Int32, topic, 10)
    pulled = PulledSubscription(ros_helper.node, Int32, topic, NEWEST_ONLY)
    try:
        ros_helper.wait_for(lambda: pulled.publisher_count() == 1, 10,
                            what="the publisher to match")
        started = time.monotonic()
        assert pulled.take(0.3) is None
        assert time.monotonic() - started >= 0.25, "take() did not wait for a message"

        gaps = SequenceGaps()
        publisher.publish(Int32(data=0))
        message, info = ros_helper.wait_for(lambda: pulled.take(0.1), 10,
                                            what="the first message")
        assert message.data == 0 and gaps.skipped(info["publication_sequence_number"]) == 0
        for number in range(1, 6):  # the taker is "busy" while these five arrive
            publisher.publish(Int32(data=number))
        time.sleep(0.5)  # the background executor spins the node meanwhile
        taken = pulled.take(1.0)
        assert taken is not None, "the executor took the messages"
        message, info = taken
        assert message.data == 5, "the newest message was not the one kept"
        assert gaps.skipped(info["publication_sequence_number"]) == 4
        assert pulled.take(0.1) is None, "the history kept older messages"
    finally:
        pulled.destroy()
        ros_helper.node.destroy_publisher(publisher)


ROS_STRING = st.characters(codec="utf-8", exclude_characters="\0")
"""What a ROS string can hold: UTF-8 text (no lone surrogates, which rclpy cannot encode)
without NUL."""


@settings(max_examples=60, deadline=None)
@given(frame_id=st.text(ROS_STRING, max_size=40), encoding=st.text(ROS_STRING, max_size=12),
       sizes=st.tuples(*[st.integers(0, 2**32 - 1)] * 3), big_endian=st.integers(0, 255),
       stamp=st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1)),
       data=st.binary(max_size=70))
def test_a_serialized_image_reads_in_place_as_rclpy_deserializes_it(
        frame_id: str, encoding: str, sizes: tuple[int, int, int], big_endian: int,
        stamp: tuple[int, int], data: bytes):
    height, width, step = sizes
    message = Image(height=height, width=width, encoding=encoding, is_bigendian=big_endian,
                    step=step, data=data)
    message.header.frame_id = frame_id
    message.header.stamp.sec, message.header.stamp.nanosec = stamp
    image = serialized_image(serialize_message(message))
    assert isinstance(image, SerializedImage), "rclpy's own bytes were not read in place"
    assert image.header == message.header
    assert (image.height, image.width, image.encoding, image.is_bigendian, image.step) == (
        height, width, encoding, big_endian, step)
    assert bytes(image.data) == data


def test_a_serialized_image_in_a_layout_not_read_here_is_deserialized_by_rclpy():
    message = Image(height=1, width=1, encoding="mono8", step=1, data=b"\x07")
    raw = bytearray(serialize_message(message))
    raw[1] = 0x03  # a parameter-list encapsulation id: the in-place reader leaves it alone
    assert read_serialized_image(bytes(raw), lambda *header: header) is None
    taken = serialized_image(bytes(raw))
    assert isinstance(taken, Image) and taken == message
