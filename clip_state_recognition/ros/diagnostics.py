"""What the ``state_recognizer`` node reports on ``/diagnostics``, as pure functions."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.runtime_stats import (
    RATE_WINDOW_S, RecognizerSnapshot, StatsSnapshot)
from clip_state_recognition.ros.state_publishers import (
    decision_values, key_value, state_text, view_values)
from clip_state_recognition.usecases.encoder_setup import EncoderSummary

TRANSPORT_LOSS_WARN = 0.1
TRANSPORT_LOSS_MIN_FRAMES = 3  # and at least this many of the recent frames lost: a warning
TRANSPORT_CURE = (
    "large frames sent best effort lose UDP fragments: let publisher and node both be "
    "reliable (image_reliability best_available or reliable, and a reliable camera driver); "
    "on one host send frames through shared memory (FASTRTPS_DEFAULT_PROFILES_FILE="
    "share/clip_state_recognition/config/fastdds_large_shm.xml); across hosts raise the "
    "kernel's socket receive buffers (sysctl net.core.rmem_max)")


@dataclass(frozen=True)
class ModelReport:
    """What the node runs, for the model status (``rejected``: one line per rejected file)."""

    model: str
    device: str
    precision: str
    recognizers: tuple[str, ...]
    prompts: int
    rejected: tuple[str, ...] = ()
    backend: str = "torch"
    threads: int | None = None
    url: str = ""
    fallback: str = ""
    cpu: str = ""
    rejected_encoders: str = ""


@dataclass(frozen=True)
class EncoderHealth:
    """Whether a remote encoder answers (``problem`` ``""``); ``fatal``: the node stopped
    retrying; ``unprocessed_s``: seconds since the last processed frame or the connection."""

    backend: str
    url: str = ""
    problem: str = ""
    fatal: bool = False
    was_connected: bool = False
    unprocessed_s: float | None = None


def model_report(embedder: Any, bank: RecognizerBank, summary: EncoderSummary, *,
                 rejected: Sequence[str]) -> ModelReport:
    """What the node runs now: ``embedder`` scoring ``bank``."""
    return ModelReport(
        model=embedder.model_ref.describe(), device=summary.device, precision=summary.precision,
        recognizers=tuple(bank.names), prompts=len(bank.prompt_texts), rejected=tuple(rejected),
        backend=summary.backend, threads=summary.threads, url=summary.url,
        fallback=summary.fallback, cpu=summary.cpu, rejected_encoders=summary.rejected)


def _named(node_name: str, camera: str, what: str) -> str:
    """``<node>: <what>``, or ``<node>: <camera> <what>`` for a named camera."""
    return f"{node_name}: {camera} {what}" if camera else f"{node_name}: {what}"


def _camera_values(camera: str) -> list[KeyValue]:
    return [key_value("camera", camera)] if camera else []


def _key_values(**values: Any) -> list[KeyValue]:
    return [key_value(key, value) for key, value in values.items()]


def input_status(snapshot: StatsSnapshot, *, node_name: str, topic: str, message_type: str,
                 stale_after_s: float, lifecycle_state: str = "active",
                 reliability: str = "", camera: str = "") -> DiagnosticStatus:
    """The image input: rates, counters, latency; warns of no, stale or lost frames if active."""
    age = snapshot.last_input_age_s
    loss = snapshot.recent_transport_loss
    if lifecycle_state != "active":
        level, message = DiagnosticStatus.OK, (f"{lifecycle_state}: not taking frames from "
                                               f"{topic} (activate the node to recognise)")
    elif age is None:
        level, message = DiagnosticStatus.WARN, f"no image received on {topic} yet"
    elif age > stale_after_s:
        level, message = DiagnosticStatus.WARN, (f"input stale: last image on {topic} "
                                                 f"{age:.1f} s ago")
    elif loss > TRANSPORT_LOSS_WARN \
            and snapshot.recent_lost_in_transport >= TRANSPORT_LOSS_MIN_FRAMES:
        level, message = DiagnosticStatus.WARN, (
            f"{loss:.0%} of the frames on {topic} lost in transport in the last "
            f"{RATE_WINDOW_S:g} s: {TRANSPORT_CURE}")
    else:
        level, message = DiagnosticStatus.OK, (
            f"{snapshot.processed_rate_hz:.1f} of {snapshot.input_rate_hz:.1f} frames/s processed")
    values = _key_values(
        topic=topic, lifecycle_state=lifecycle_state, message_type=message_type,
        reliability=reliability or None, input_rate_hz=round(snapshot.input_rate_hz, 3),
        processed_rate_hz=round(snapshot.processed_rate_hz, 3), frames_received=snapshot.received,
        frames_processed=snapshot.processed, frames_reused=snapshot.reused,
        frames_dropped=snapshot.dropped, frames_skipped_busy=snapshot.skipped_busy,
        frames_lost_in_transport=snapshot.lost_in_transport,
        transport_loss_recent=round(loss, 3), bad_messages=snapshot.bad,
        failed_frames=snapshot.failed, latency_median_ms=snapshot.latency_median_ms,
        latency_p95_ms=snapshot.latency_p95_ms, compute_median_ms=snapshot.compute_median_ms,
        score_median_ms=snapshot.score_median_ms, last_input_age_s=age)
    values += [key_value(f"bad_{fault}", count)
               for fault, count in sorted(snapshot.bad_by_field.items())]
    return DiagnosticStatus(level=level, name=_named(node_name, camera, "input"), message=message,
                            hardware_id=topic, values=values + _camera_values(camera))


def _encoder_level(encoder: EncoderHealth | None, stale_after_s: float
                   ) -> tuple[bytes, str] | None:
    if encoder is None or not encoder.problem:
        return None
    where = f"encoder server {encoder.url}" if encoder.url else "encoder"
    if encoder.fatal:
        return DiagnosticStatus.ERROR, (f"{where} cannot be used (not retrying; fix the "
                                        f"parameters and reconfigure): {encoder.problem}")
    unprocessed = encoder.unprocessed_s
    if encoder.was_connected and unprocessed is not None and unprocessed >= stale_after_s:
        return DiagnosticStatus.ERROR, (f"{where} lost: no frame recognised for "
                                        f"{unprocessed:.1f} s, retrying: {encoder.problem}")
    state = "unreachable, retrying" if encoder.was_connected else "not connected yet, retrying"
    return DiagnosticStatus.WARN, f"{where} {state}: {encoder.problem}"


def model_status(report: ModelReport | None, *, node_name: str,
                 encoder: EncoderHealth | None = None,
                 stale_after_s: float = float("inf")) -> DiagnosticStatus:
    """The model, its encoder and the loaded recognizers (``report``: ``None`` while none);
    warns of rejected files and an encoder not answering, errs once it is lost or unusable."""
    encoder_problem = _encoder_level(encoder, stale_after_s)
    server = _key_values(backend=encoder.backend, url=encoder.url or None,
                         encoder_problem=encoder.problem or None) if encoder else []
    if report is None:
        level, message = encoder_problem or (DiagnosticStatus.OK, "unconfigured: no model loaded")
        return DiagnosticStatus(level=level, name=f"{node_name}: model", message=message,
                                values=[key_value("model", None), *server])
    level = DiagnosticStatus.WARN if report.rejected else DiagnosticStatus.OK
    message = (f"{len(report.recognizers)} recognizer(s) on {report.model} "
               f"({report.backend} {report.precision} on {report.device})"
               + (f", {len(report.rejected)} file(s) rejected" if report.rejected else ""))
    if report.fallback:
        level = max(level, DiagnosticStatus.WARN)
        message += f"; requested backend not used: {report.fallback}"
    if encoder_problem is not None:
        level, message = max(level, encoder_problem[0]), encoder_problem[1]
    values = _key_values(
        model=report.model, device=report.device, backend=report.backend,
        precision=report.precision, threads=report.threads, url=report.url or None,
        fallback=report.fallback or None, cpu=report.cpu or None,
        encoders_not_chosen=report.rejected_encoders or None,
        encoder_problem=encoder.problem or None if encoder else None,
        recognizers=", ".join(report.recognizers), prompts=report.prompts)
    values += [key_value(f"rejected_{index}", text)
               for index, text in enumerate(report.rejected)]
    return DiagnosticStatus(level=level, name=f"{node_name}: model", message=message,
                            hardware_id=report.device, values=values)


def recognizer_status(recognizer: RecognizerSnapshot, *, node_name: str, topic: str,
                      camera: str = "") -> DiagnosticStatus:
    """One recognizer's last published decision on ``camera`` and how old it is."""
    values = decision_values(state=recognizer.state, raw_state=recognizer.raw_state,
                              score=recognizer.score, threshold=recognizer.threshold,
                              margin=recognizer.margin)
    values.append(key_value("age_s", round(recognizer.age_s, 3)))
    values += view_values(in_view=recognizer.in_view, in_view_age_s=recognizer.in_view_age_s,
                           gate_margin=recognizer.gate_margin)
    return DiagnosticStatus(level=DiagnosticStatus.OK, message=state_text(recognizer.state),
                            name=_named(node_name, camera, recognizer.name), hardware_id=topic,
                            values=values + _camera_values(camera))


@dataclass(frozen=True)
class CameraReport:
    """One camera of the node, for ``/diagnostics`` (``camera`` ``""``: the unnamed one)."""

    camera: str
    topic: str
    snapshot: StatsSnapshot
    message_type: str
    reliability: str = ""


def node_diagnostics(cameras: Sequence[CameraReport], report: ModelReport | None, *, stamp: Any,
                     node_name: str, stale_after_s: float, lifecycle_state: str = "active",
                     encoder: EncoderHealth | None = None) -> DiagnosticArray:
    """The node's ``/diagnostics``: every camera's input, the model, every camera's recognizers."""
    array = DiagnosticArray()
    array.header.stamp = stamp
    array.status = [input_status(camera.snapshot, node_name=node_name, topic=camera.topic,
                                 message_type=camera.message_type, stale_after_s=stale_after_s,
                                 lifecycle_state=lifecycle_state, reliability=camera.reliability,
                                 camera=camera.camera) for camera in cameras]
    array.status.append(model_status(report, node_name=node_name, encoder=encoder,
                                     stale_after_s=stale_after_s))
    array.status += [recognizer_status(recognizer, node_name=node_name, topic=camera.topic,
                                       camera=camera.camera)
                     for camera in cameras for recognizer in camera.snapshot.recognizers]
    return array
