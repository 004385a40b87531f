"""What a configured node recognises with, and the inference thread that recognises."""

from __future__ import annotations

import gc
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rclpy.node import Node

from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.embedders import ImageEmbedder
from clip_state_recognition.core.encoders import default_threads
from clip_state_recognition.core.image_decode import ImageFieldError
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.preprocess import limit_image_threads
from clip_state_recognition.core.recognizer_file import Recognizer
from clip_state_recognition.errors import ClipStateError, EncoderUnavailableError, ImageDecodeError
from clip_state_recognition.ros import diagnostics, parameters
from clip_state_recognition.ros.fault_reports import FaultReporter
from clip_state_recognition.ros.frame_source import TAKE_TIMEOUT_S, Frame, FrameSource, take_frames
from clip_state_recognition.ros.remote_encoder import RemoteEncoder
from clip_state_recognition.ros.state_publishers import FrameWaiters, StatePublishers
from clip_state_recognition.usecases.encoder_setup import (
    EncoderOptions, EncoderSummary, build_local_embedder, encoder_summary, rejudged_embedder)
from clip_state_recognition.usecases.recognizer_loading import (
    read_recognizers, recognizers_problem, reload_line, running_line)
from clip_state_recognition.usecases.scoring import FramePipeline, resolve_recognizer_paths


class RecognitionSlot:
    """The node's encoder, recognizers, pipeline and state publishers, made, swapped and freed
    under one lock; with ``backend`` triton, filled once the server answers."""

    def __init__(self, node: Node, *, spec: ModelSpec, options: EncoderOptions,
                 sources: Sequence[FrameSource], faults: FaultReporter):
        self._node = node
        self._log = node.get_logger()
        self._spec = spec
        self._options = options
        self._sources = tuple(sources)
        self._lock = threading.RLock()
        self.remote = RemoteEncoder(options, install=self._install_remote, logger=self._log,
                                    faults=faults)
        self.embedder: Any | None = None
        self._choice: Any = None  # how the local encoder was chosen
        self.summary: EncoderSummary | None = None
        self.pipeline: FramePipeline | None = None
        self.outputs: StatePublishers | None = None
        self.load_errors: list[str] = []  # a line per file or recognizer the last load rejected

    @property
    def configured(self) -> bool:
        """Whether ``configure`` ran (with a server, possibly still waiting for it)."""
        return self.outputs is not None

    def current(self) -> tuple[FramePipeline | None, StatePublishers | None]:
        """The pipeline and state publishers now; tries the encoder server first if due."""
        if self.pipeline is None and self.configured:
            self.remote.connect()
        return self.pipeline, self.outputs

    def configure(self) -> None:
        """Load the model and recognizers, make the publishers (on failure the slot is emptied)."""
        try:
            with self._lock:
                self._configure()
        except Exception:
            self.release()
            raise

    def _configure(self) -> None:
        self.remote.reset()
        options = self._options
        limit_image_threads(options.encoder_threads or default_threads())
        if options.remote:
            self.outputs = self._make_outputs()
            self._log.info(f"backend triton: no local model; connecting to "
                           f"{options.triton_url} (model '{options.triton_model}') once active")
            return
        what = (f"encoder bundle {options.bundle}" if options.bundle is not None
                else f"model {self._spec.model_ref().describe()}")
        self._log.info(f"loading {what} (backend {options.backend}, precision "
                       f"{options.precision}) ...")
        embedder, self._choice = build_local_embedder(
            self._spec, options, warn=self._log.warning, info=self._log.info,
            recognizer_paths=self._paths())
        bank = RecognizerBank.build(self._read(self._paths(), embedder), embedder)
        self.outputs = self._make_outputs()
        self._install(embedder, bank)

    def release(self) -> None:
        """Drop the pipeline, the model and the publishers; empty the CUDA cache if used."""
        with self._lock:
            on_cuda = str(getattr(self.embedder, "device", "cpu")).startswith("cuda")
            if self.outputs is not None:
                self.outputs.destroy()
            self.outputs = self.pipeline = self.embedder = self.summary = self._choice = None
            self._forget_recognizers_except(())
        gc.collect()
        if on_cuda:
            import torch

            torch.cuda.empty_cache()

    def reload(self, values: Any = None) -> tuple[bool, str]:
        """Re-read the recognizer files (``values``: a new ``recognizers`` value); the
        ``~/reload`` answer ``(success, message)``. On failure the bank stays."""
        name = self._node.get_fully_qualified_name()
        with self._lock:
            pipeline, embedder = self.pipeline, self.embedder
            if pipeline is None and self.configured:
                return False, (f"{name} is waiting for the encoder server "
                               f"{self._options.triton_url}: recognizers load once it answers")
            if pipeline is None or embedder is None:
                return False, (f"{name} is unconfigured: no model to load recognizers for; "
                               f"configure it first (ros2 lifecycle set {name} configure)")
            try:
                paths = self._paths(values)
                rejudged = rejudged_embedder(self._spec, self._options, self.summary,
                                             warn=self._log.warning, info=self._log.info,
                                             recognizer_paths=paths)
                if rejudged is not None:
                    embedder = rejudged[0]
                recognizers = self._read(paths, embedder)
                before = getattr(embedder, "prompts_encoded", 0) or 0
                bank = RecognizerBank.build(recognizers, embedder)
            except ClipStateError as error:
                kept = ", ".join(pipeline.bank.names)
                return False, f"reload failed, still running {kept}: {error}"
            encoded = (getattr(embedder, "prompts_encoded", 0) or 0) - before
            if rejudged is not None:
                self._swap_embedder(*rejudged, pipeline=pipeline)
            self._apply(bank)
        message = reload_line(bank, encoded=encoded, rejected=self.load_errors)
        self._log.info(message)
        return True, message

    def _swap_embedder(self, embedder: Any, choice: Any, *, pipeline: FramePipeline) -> None:
        was = self.summary
        self.embedder, self._choice = embedder, choice
        self.summary = summary = encoder_summary(embedder, self._options, choice)
        pipeline.swap_embedder(embedder)
        if was is not None and (was.backend, was.precision) != (summary.backend,
                                                                  summary.precision):
            self._log.warning(f"reload: the new recognizers need {summary.backend} "
                              f"{summary.precision}, not {was.backend} {was.precision}: "
                              f"{summary.fallback or summary.rejected}")
        else:
            self._log.info(f"reload: {summary.backend} {summary.precision} judged again on "
                           "the new recognizers: kept")

    def configure_stability(self) -> None:
        """Apply the stability parameters (under the pipeline's lock, between two frames)."""
        pipeline = self.pipeline
        if pipeline is not None:
            default, overrides = parameters.stability_settings(self._node, pipeline.bank.names)
            pipeline.configure_stability(default, overrides)

    def configure_reuse(self) -> None:
        """Apply the ``reuse_*`` parameters to the running pipeline."""
        pipeline = self.pipeline
        if pipeline is not None:
            pipeline.configure_reuse(parameters.reuse_config(self._node))

    def recognizers_problem(self, values: list[str]) -> str | None:
        """Why a new ``recognizers`` value would load nothing (``None``: it loads, or no model)."""
        embedder = self.embedder
        if embedder is None:
            return None
        return recognizers_problem(self._paths(values), embedder)

    def model_report(self) -> diagnostics.ModelReport | None:
        """The model and recognizers for ``/diagnostics`` (``None`` while nothing runs)."""
        pipeline, embedder, summary = self.pipeline, self.embedder, self.summary
        if pipeline is None or embedder is None or summary is None:
            return None
        return diagnostics.model_report(embedder, pipeline.bank, summary,
                                        rejected=self.load_errors)

    def _paths(self, values: Any = None) -> list[Path]:
        if values is None:
            values = self._node.get_parameter("recognizers").value
        return resolve_recognizer_paths(list(values or []), share_dir=parameters.share_directory())

    def _read(self, paths: Sequence[Path], embedder: Any) -> list[Recognizer]:
        load = read_recognizers(paths, embedder, error=self._log.error, warning=self._log.warning)
        self.load_errors = load.rejected
        return load.require()

    def _make_outputs(self) -> StatePublishers:
        node = self._node
        return StatePublishers(
            node, prefix=str(node.get_parameter("state_prefix").value).rstrip("/") or "/state",
            publish_scores=bool(node.get_parameter("publish_scores").value),
            cameras=[source.camera for source in self._sources])

    def _forget_recognizers_except(self, names: Sequence[str]) -> None:
        for source in self._sources:
            source.stats.forget_recognizers_except(names)

    def _install(self, embedder: Any, bank: RecognizerBank, *,
                 frames: ImageEmbedder | None = None) -> None:
        """Start scoring ``bank`` with ``embedder`` (``frames``: another frames embedder)."""
        self.embedder = embedder
        self.summary = summary = encoder_summary(embedder, self._options, self._choice)
        self.pipeline = FramePipeline(frames or embedder, bank,
                                      cameras=[source.camera for source in self._sources],
                                      reuse=parameters.reuse_config(self._node))
        self._apply(bank)
        self._log.info(running_line(embedder, bank, summary))

    def _install_remote(self, client: Any) -> None:
        with self._lock:
            if not self.configured:
                return
            bank = RecognizerBank.build(self._read(self._paths(), client), client)
            self.remote.connected(client)
            self._install(client, bank, frames=self.remote)

    def _apply(self, bank: RecognizerBank) -> None:
        pipeline, outputs = self.pipeline, self.outputs
        if pipeline is None or outputs is None:
            return
        parameters.declare_stability_parameters(self._node, bank.names, report=self._log.error)
        gated = {name for name, has_gate in zip(bank.names, bank.gated) if has_gate}
        outputs.keep(bank.names, gated=gated)
        pipeline.swap_bank(bank)
        self.configure_stability()
        self._forget_recognizers_except(bank.names)


def decode_fault(error: ImageDecodeError) -> tuple[str, str]:
    """The ``(field, fault)`` a bad frame is counted and throttled under."""
    if isinstance(error, ImageFieldError):
        return error.field, error.fault
    return "data", "invalid"


WORKER_JOIN_S = 10.0


class InferenceLoop:
    """Takes every camera's newest frame, embeds them in one pass, publishes each camera's states
    and answers ``~/recognize``, on the inference thread until stopped; bad frames are counted
    and logged (throttled), frames the encoder cannot take now are dropped."""

    def __init__(self, sources: Sequence[FrameSource], *,
                 current: Callable[[], tuple[FramePipeline | None, StatePublishers | None]],
                 waiters: FrameWaiters, faults: FaultReporter, context_ok: Callable[[], bool]):
        self._sources = {source.camera: source for source in sources}
        self._topic = ", ".join(source.topic for source in sources)
        self._current = current
        self._waiters = waiters
        self._faults = faults
        self._context_ok = context_ok
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self.sequence = 0  # batches of frames taken: ~/recognize answers with a later one

    def start(self) -> None:
        """Start the inference thread."""
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self.run, args=(self._stopping,),
                                        name="inference", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the inference thread; waits for its frames, up to :data:`WORKER_JOIN_S`."""
        self._stopping.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread.is_alive() and threading.current_thread() is not thread:
            thread.join(timeout=WORKER_JOIN_S)

    def run(self, stopping: threading.Event) -> None:
        """Take and handle frames until ``stopping`` is set."""
        report = self._faults.report
        while not stopping.is_set():
            try:
                frames = take_frames(list(self._sources.values()), stopping)
            except Exception as error:  # reported; shutdown ends the loop
                if stopping.is_set() or not self._context_ok():
                    break
                report("take", f"taking frames from {self._topic} failed: "
                       f"{type(error).__name__}: {error}", error=True)
                stopping.wait(TAKE_TIMEOUT_S)
                continue
            pipeline, outputs = self._current()
            if not frames:
                continue
            self.sequence += 1
            try:
                self.handle(self.sequence, frames, pipeline=pipeline, outputs=outputs)
            except Exception as error:  # one bad frame never stops the node
                if stopping.is_set() or not self._context_ok():
                    break
                for camera in frames:
                    self._sources[camera].stats.record_failed()
                report("processing", f"frames from {self._topic} failed in the model: "
                       f"{type(error).__name__}: {error}", error=True)

    def _drop(self, frames: dict[str, Frame]) -> None:
        for camera in frames:
            self._sources[camera].stats.record_dropped()

    def handle(self, sequence: int, frames: dict[str, Frame], *,
               pipeline: FramePipeline | None, outputs: StatePublishers | None) -> None:
        """Decode, embed together, score per camera, publish, answer ``~/recognize``."""
        if pipeline is None or outputs is None:
            self._drop(frames)
            return
        sources = self._sources
        try:
            batch = pipeline.process({camera: frame.message for camera, frame in frames.items()},
                                     sources={camera: sources[camera].topic for camera in frames})
        except EncoderUnavailableError as error:
            self._drop(frames)
            self._faults.report("encoder", f"frames dropped: {error}")
            return
        for camera, bad in batch.bad.items():
            field_name, fault = decode_fault(bad)
            sources[camera].stats.record_bad(field_name)
            self._faults.report(f"bad:{camera}:{field_name}/{fault}", f"bad image skipped: {bad}")
        for camera, processed in batch.processed.items():
            frame = frames[camera]
            outputs.publish(camera, frame.message.header, processed)
            sources[camera].stats.record_processed(
                time.monotonic(), received_at=frame.received_at, compute_s=processed.compute_s,
                score_s=processed.score_s, results=processed.results, states=processed.states,
                views=processed.views, reused=processed.reused)
        if batch.processed:
            camera, processed = next(iter(batch.processed.items()))
            self._waiters.answer(sequence, frames[camera].message.header, processed.results,
                                 processed.states, views=processed.views, camera=camera or None)
