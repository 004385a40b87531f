"""The node's diagnostic messages, built from a stats snapshot without running a node."""

from __future__ import annotations

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
from std_msgs.msg import Header

from clip_state_recognition.core.bank import StateResult
from clip_state_recognition.core.runtime_stats import RecognizerSnapshot, StatsSnapshot
from clip_state_recognition.ros import diagnostics, state_publishers

TOPIC = "/head_camera/image_raw"
NODE = "state_recognizer"


def snapshot(*, age_s: float | None, recognizers: tuple[RecognizerSnapshot, ...] = ()
             ) -> StatsSnapshot:
    return StatsSnapshot(received=12, processed=9, dropped=3, bad=2,
                         bad_by_field={"encoding": 2}, failed=1, input_rate_hz=10.04,
                         processed_rate_hz=7.5, latency_median_ms=41.0, latency_p95_ms=None,
                         compute_median_ms=30.25, score_median_ms=0.5, last_input_age_s=age_s,
                         recognizers=recognizers)


def values(status: DiagnosticStatus) -> dict[str, str]:
    return {pair.key: pair.value for pair in status.values}


def input_status(age_s: float | None) -> DiagnosticStatus:
    return diagnostics.input_status(snapshot(age_s=age_s), node_name=NODE, topic=TOPIC,
                                    message_type="sensor_msgs/msg/Image", stale_after_s=2.0)


def test_input_status_reports_rates_and_counters_of_a_live_camera():
    status = input_status(0.1)
    assert status.level == DiagnosticStatus.OK
    assert status.name == f"{NODE}: input" and status.hardware_id == TOPIC
    assert status.message == "7.5 of 10.0 frames/s processed"
    shown = values(status)
    assert shown["frames_received"] == "12" and shown["frames_processed"] == "9"
    assert shown["frames_dropped"] == "3" and shown["bad_messages"] == "2"
    assert shown["failed_frames"] == "1" and shown["bad_encoding"] == "2"
    assert shown["latency_p95_ms"] == "n/a" and shown["compute_median_ms"] == "30.25"
    assert shown["message_type"] == "sensor_msgs/msg/Image"


def test_input_status_warns_before_the_first_image_and_when_the_camera_goes_quiet():
    silent = input_status(None)
    assert silent.level == DiagnosticStatus.WARN
    assert silent.message == f"no image received on {TOPIC} yet"
    stale = input_status(3.5)
    assert stale.level == DiagnosticStatus.WARN
    assert stale.message == f"input stale: last image on {TOPIC} 3.5 s ago"


def test_model_status_warns_while_a_recognizer_file_is_rejected():
    report = diagnostics.ModelReport(model="ViT-B-32/openai", device="cpu", precision="fp32",
                                     recognizers=("door_open", "light_on"), prompts=7)
    fine = diagnostics.model_status(report, node_name=NODE)
    assert fine.level == DiagnosticStatus.OK
    assert fine.message == "2 recognizer(s) on ViT-B-32/openai (torch fp32 on cpu)"
    assert values(fine)["recognizers"] == "door_open, light_on"
    assert values(fine)["prompts"] == "7"
    rejected = diagnostics.ModelReport(**{**report.__dict__, "rejected": ("bad.yaml: no name",)})
    warned = diagnostics.model_status(rejected, node_name=NODE)
    assert warned.level == DiagnosticStatus.WARN
    assert warned.message.endswith(", 1 file(s) rejected")
    assert values(warned)["rejected_0"] == "bad.yaml: no name"


def test_model_status_names_the_backend_running_and_warns_after_a_fallback():
    report = diagnostics.ModelReport(model="m", device="cpu", precision="fp32",
                                     recognizers=("door_open",), prompts=2, backend="torch",
                                     threads=1, fallback="embedding cosine 0.9 below 0.9999")
    status = diagnostics.model_status(report, node_name=NODE)
    assert status.level == DiagnosticStatus.WARN
    assert status.message == ("1 recognizer(s) on m (torch fp32 on cpu); requested backend "
                              "not used: embedding cosine 0.9 below 0.9999")
    assert values(status)["backend"] == "torch"
    assert values(status)["threads"] == "1"


def test_a_remote_encoder_warns_while_connecting_and_errs_once_lost_for_stale_input_s():
    waiting = diagnostics.EncoderHealth(backend="triton", url="http://h:8000",
                                        problem="cannot reach it", unprocessed_s=30.0)
    status = diagnostics.model_status(None, node_name=NODE, encoder=waiting,
                                      stale_after_s=2.0)
    assert status.level == DiagnosticStatus.WARN
    assert status.message == ("encoder server http://h:8000 not connected yet, retrying: "
                              "cannot reach it")
    report = diagnostics.ModelReport(model="m", device="triton:cpu", precision="server",
                                     recognizers=("door_open",), prompts=2, backend="triton",
                                     url="http://h:8000")
    fine = diagnostics.EncoderHealth(backend="triton", url="http://h:8000",
                                     was_connected=True, unprocessed_s=0.1)
    assert diagnostics.model_status(report, node_name=NODE, encoder=fine,
                                    stale_after_s=2.0).level == DiagnosticStatus.OK
    lost = diagnostics.EncoderHealth(backend="triton", url="http://h:8000", problem="down",
                                     was_connected=True, unprocessed_s=1.0)
    assert diagnostics.model_status(report, node_name=NODE, encoder=lost,
                                    stale_after_s=2.0).level == DiagnosticStatus.WARN
    stale = diagnostics.EncoderHealth(**{**lost.__dict__, "unprocessed_s": 2.5})
    status = diagnostics.model_status(report, node_name=NODE, encoder=stale, stale_after_s=2.0)
    assert status.level == DiagnosticStatus.ERROR
    assert status.message == ("encoder server http://h:8000 lost: no frame recognised for "
                              "2.5 s, retrying: down")
    unusable = diagnostics.EncoderHealth(backend="triton", url="http://h:8000",
                                         problem="not a clip-state encoder", fatal=True)
    assert diagnostics.model_status(None, node_name=NODE, encoder=unusable
                                    ).level == DiagnosticStatus.ERROR


def test_node_diagnostics_list_input_model_then_every_recognizer():
    door = RecognizerSnapshot(name="door_open", state=True, raw_state=False, score=0.31,
                              threshold=0.3, margin=0.01, age_s=0.12345)
    report = diagnostics.ModelReport(model="m", device="cpu", precision="fp32",
                                     recognizers=("door_open",), prompts=2)
    camera = diagnostics.CameraReport(camera="", topic=TOPIC,
                                      snapshot=snapshot(age_s=0.1, recognizers=(door,)),
                                      message_type="sensor_msgs/msg/Image")
    array = diagnostics.node_diagnostics([camera], report, stamp=Time(sec=5), node_name=NODE,
                                         stale_after_s=2.0)
    assert array.header.stamp.sec == 5
    assert [status.name for status in array.status] == [
        f"{NODE}: input", f"{NODE}: model", f"{NODE}: door_open"]
    recognizer = array.status[2]
    assert recognizer.message == "true"
    assert values(recognizer) == {"state": "true", "raw_state": "false", "score": "0.31",
                                  "threshold": "0.3", "margin": "0.01", "age_s": "0.123",
                                  "in_view": "true", "in_view_age_s": "n/a",
                                  "gate_margin": "n/a"}


def test_a_gated_recognizer_s_diagnostics_say_out_of_view_and_since_when():
    held = RecognizerSnapshot(name="door_open", state=None, raw_state=True, score=0.31,
                              threshold=0.3, margin=0.01, age_s=0.1, in_view=False,
                              gated=True, in_view_age_s=None, gate_margin=-0.02)
    status = diagnostics.recognizer_status(held, node_name=NODE, topic=TOPIC)
    assert status.message == "unknown"
    assert values(status)["in_view"] == "false" and values(status)["gate_margin"] == "-0.02"
    assert values(status)["state"] == "n/a" and values(status)["in_view_age_s"] == "n/a"


def test_frame_states_copy_the_header_and_skip_recognizers_without_publishers():
    header = Header(stamp=Time(sec=7, nanosec=11), frame_id="head_camera")
    results = [StateResult("door_open", True, 0.4, 0.3, 0.1),
               StateResult("light_on", False, 0.1, 0.2, -0.1)]
    array = state_publishers.frame_states(header, results, [False, False], names={"door_open"})
    assert (array.header.stamp.sec, array.header.stamp.nanosec) == (7, 11)
    assert [status.name for status in array.status] == ["door_open"]
    door = array.status[0]
    assert door.message == "false" and door.hardware_id == "head_camera"
    assert values(door) == {"state": "false", "raw_state": "true", "score": "0.4",
                            "threshold": "0.3", "margin": "0.1"}
    assert len(state_publishers.frame_states(header, results, [True, True]).status) == 2


def test_high_transport_loss_warns_with_the_cure_and_busy_skips_do_not():
    def status(**counts) -> DiagnosticStatus:
        lossy = StatsSnapshot(**{**snapshot(age_s=0.1).__dict__, **counts})
        return diagnostics.input_status(lossy, node_name=NODE, topic=TOPIC,
                                        message_type="sensor_msgs/msg/Image",
                                        stale_after_s=2.0, reliability="best_effort")

    lossy = status(lost_in_transport=30, skipped_busy=2, recent_received=50,
                   recent_lost_in_transport=30)
    assert lossy.level == DiagnosticStatus.WARN
    assert lossy.message.startswith(f"60% of the frames on {TOPIC} lost in transport")
    for cure in ("reliable", "fastdds_large_shm.xml", "net.core.rmem_max"):
        assert cure in lossy.message
    shown = values(lossy)
    assert shown["frames_lost_in_transport"] == "30" and shown["frames_skipped_busy"] == "2"
    assert shown["transport_loss_recent"] == "0.6" and shown["reliability"] == "best_effort"
    busy = status(skipped_busy=40, recent_received=50, recent_lost_in_transport=2)
    assert busy.level == DiagnosticStatus.OK, "skips while busy are the design, not a fault"


def test_an_inactive_or_unconfigured_node_says_so_without_warning():
    inactive = diagnostics.input_status(snapshot(age_s=None), node_name=NODE, topic=TOPIC,
                                        message_type="sensor_msgs/msg/Image",
                                        stale_after_s=2.0, lifecycle_state="inactive")
    assert inactive.level == DiagnosticStatus.OK
    assert inactive.message == (f"inactive: not taking frames from {TOPIC} (activate the "
                                "node to recognise)")
    assert values(inactive)["lifecycle_state"] == "inactive"
    unconfigured = diagnostics.model_status(None, node_name=NODE)
    assert unconfigured.level == DiagnosticStatus.OK
    assert unconfigured.message == "unconfigured: no model loaded"


def test_several_cameras_get_an_input_status_and_decisions_each_one_going_stale_alone():
    door = RecognizerSnapshot(name="door_open", state=True, raw_state=True, score=0.4,
                              threshold=0.3, margin=0.1, age_s=0.2)
    report = diagnostics.ModelReport(model="m", device="cpu", precision="fp32",
                                     recognizers=("door_open",), prompts=2)
    cameras = [diagnostics.CameraReport(camera="front", topic="/front/image",
                                        snapshot=snapshot(age_s=0.1, recognizers=(door,)),
                                        message_type="sensor_msgs/msg/Image"),
               diagnostics.CameraReport(camera="rear", topic="/rear/image",
                                        snapshot=snapshot(age_s=3.0),
                                        message_type="sensor_msgs/msg/Image")]
    array = diagnostics.node_diagnostics(cameras, report, stamp=Time(sec=5), node_name=NODE,
                                         stale_after_s=2.0)
    by_name = {status.name: status for status in array.status}
    assert list(by_name) == [f"{NODE}: front input", f"{NODE}: rear input", f"{NODE}: model",
                             f"{NODE}: front door_open"]
    front, rear = by_name[f"{NODE}: front input"], by_name[f"{NODE}: rear input"]
    assert front.level == DiagnosticStatus.OK and values(front)["camera"] == "front"
    assert rear.level == DiagnosticStatus.WARN
    assert rear.message == "input stale: last image on /rear/image 3.0 s ago"
    assert values(by_name[f"{NODE}: front door_open"])["camera"] == "front"


def test_several_cameras_report_the_encoder_servers_health_in_the_model_status():
    cameras = [diagnostics.CameraReport(camera="front", topic="/front/image",
                                        snapshot=snapshot(age_s=0.1),
                                        message_type="sensor_msgs/msg/Image")]
    waiting = diagnostics.EncoderHealth(backend="triton", url="http://h:8000",
                                        problem="cannot reach it", unprocessed_s=30.0)
    array = diagnostics.node_diagnostics(cameras, None, stamp=Time(sec=5), node_name=NODE,
                                         stale_after_s=2.0, encoder=waiting)
    model = array.status[1]
    assert model.name == f"{NODE}: model" and model.level == DiagnosticStatus.WARN
    assert model.message == ("encoder server http://h:8000 not connected yet, retrying: "
                             "cannot reach it")
    assert values(model)["url"] == "http://h:8000"


def test_frame_states_of_a_camera_name_it_in_every_status():
    header = Header(stamp=Time(sec=7), frame_id="rear_optical")
    array = state_publishers.frame_states(header, [StateResult("door_open", True, 0.4, 0.3, 0.1)],
                                     [True], camera="rear")
    assert array.header.frame_id == "rear_optical"
    assert values(array.status[0])["camera"] == "rear"
