"""The pulled image subscription: the executor leaves it alone, the taker gets the newest."""

from __future__ import annotations

import time

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32

from clip_state_recognition.ros.frame_source import PulledSubscription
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
