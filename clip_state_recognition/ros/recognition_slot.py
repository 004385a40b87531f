"""What a configured node recognises with: encoder, recognizer bank, pipeline, state publishers.

``configure`` fills the slot (the model loaded, the recognizers read for it, the publishers
made), ``~/reload`` and a new ``recognizers`` value swap its bank, ``cleanup`` empties it; the
inference thread asks :meth:`RecognitionSlot.current` for the pipeline and the outputs once
per turn. With ``backend`` triton the slot is configured without an encoder: ``current`` fills
it once the server answers, and the pipeline then embeds frames through the
:class:`~clip_state_recognition.ros.remote_encoder.RemoteEncoder` (unavailable while the
server does not answer). Everything that makes, swaps or frees its parts holds one lock.
"""

from __future__ import annotations

import gc
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rclpy.node import Node

from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.embedders import ImageEmbedder
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.recognizer_file import Recognizer
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.ros import diagnostics, parameters
from clip_state_recognition.ros.fault_reports import FaultReporter
from clip_state_recognition.ros.frame_source import FrameSource
from clip_state_recognition.ros.remote_encoder import RemoteEncoder
from clip_state_recognition.ros.state_publishers import StatePublishers
from clip_state_recognition.usecases.encoder_setup import (
    EncoderOptions,
    EncoderSummary,
    build_local_embedder,
    encoder_summary,
)
from clip_state_recognition.usecases.recognizer_loading import (
    read_recognizers,
    recognizers_problem,
    reload_line,
    running_line,
)
from clip_state_recognition.usecases.scoring import FramePipeline, resolve_recognizer_paths


class RecognitionSlot:
    """The node's encoder, recognizers, pipeline and state publishers (see the module).

    Args:
        node: the node (its logger, parameters and publishers).
        spec: the model to load (unless a bundle or a server is used).
        options: the encoder options.
        sources: the cameras (their counters' recognizers follow the bank).
        faults: the node's throttled fault log (for the encoder server).
    """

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
        """The encoder server's connection state (``backend`` triton)."""
        self.embedder: Any | None = None
        self._choice: Any = None
        """How the local encoder was chosen (``None``: a server or a user's bundle)."""
        self.summary: EncoderSummary | None = None
        self.pipeline: FramePipeline | None = None
        self.outputs: StatePublishers | None = None
        """The state publishers (``None``: unconfigured)."""
        self.load_errors: list[str] = []
        """One line per recognizer file or recognizer the last load rejected."""

    @property
    def configured(self) -> bool:
        """Whether ``configure`` ran (with a server, possibly still waiting for it)."""
        return self.outputs is not None

    def current(self) -> tuple[FramePipeline | None, StatePublishers | None]:
        """The pipeline and state publishers to score with now (inference thread).

        Configured for an encoder server that has not answered yet, one connection attempt
        is made first, when its retry gate allows.
        """
        if self.pipeline is None and self.configured:
            self.remote.connect()
        return self.pipeline, self.outputs

    def configure(self) -> None:
        """Load the model and the recognizers and make the state publishers.

        Raises:
            ClipStateError: no valid recognizer, or the model cannot be loaded; the slot is
                empty again.
        """
        try:
            with self._lock:
                self._configure()
        except Exception:
            self.release()
            raise

    def _configure(self) -> None:
        self.remote.reset()
        options = self._options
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
        """Re-read the recognizer files (``values``: a new ``recognizers`` value).

        Returns:
            ``(success, message)``, the ``~/reload`` answer; on failure the running bank stays.
        """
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
                recognizers = self._read(self._paths(values), embedder)
                before = getattr(embedder, "prompts_encoded", 0) or 0
                bank = RecognizerBank.build(recognizers, embedder)
            except ClipStateError as error:
                kept = ", ".join(pipeline.bank.names)
                return False, f"reload failed, still running {kept}: {error}"
            encoded = (getattr(embedder, "prompts_encoded", 0) or 0) - before
            self._apply(bank)
        message = reload_line(bank, encoded=encoded, rejected=self.load_errors)
        self._log.info(message)
        return True, message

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
        """Why a new ``recognizers`` value would load nothing (``None``: it loads).

        Unconfigured, there is no model to check against: configuration checks the files.
        """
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
        return resolve_recognizer_paths(list(values or []),
                                        share_dir=parameters.share_directory())

    def _read(self, paths: Sequence[Path], embedder: Any) -> list[Recognizer]:
        """Load the files, log one error per broken file; raise if none is valid."""
        load = read_recognizers(paths, embedder, error=self._log.error,
                                warning=self._log.warning)
        self.load_errors = load.rejected
        return load.require()

    def _make_outputs(self) -> StatePublishers:
        """The state publishers of every camera."""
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
        """Start scoring with ``embedder`` (``frames``: a different frames embedder) and
        ``bank`` (under the lock)."""
        self.embedder = embedder
        self.summary = summary = encoder_summary(embedder, self._options, self._choice)
        self.pipeline = FramePipeline(frames or embedder, bank,
                                      cameras=[source.camera for source in self._sources],
                                      reuse=parameters.reuse_config(self._node))
        self._apply(bank)
        self._log.info(running_line(embedder, bank, summary))

    def _install_remote(self, client: Any) -> None:
        """Load the recognizers for the server's model and start scoring (inference thread)."""
        with self._lock:
            if not self.configured:
                return
            bank = RecognizerBank.build(self._read(self._paths(), client), client)
            self.remote.connected(client)
            self._install(client, bank, frames=self.remote)

    def _apply(self, bank: RecognizerBank) -> None:
        """Make the outputs and stability parameters of ``bank`` and start scoring with it."""
        pipeline, outputs = self.pipeline, self.outputs
        if pipeline is None or outputs is None:
            return
        parameters.declare_stability_parameters(self._node, bank.names, report=self._log.error)
        gated = {name for name, has_gate in zip(bank.names, bank.gated) if has_gate}
        outputs.keep(bank.names, gated=gated)
        pipeline.swap_bank(bank)
        self.configure_stability()
        self._forget_recognizers_except(bank.names)
