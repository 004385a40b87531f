"""``state_recognizer``: the live node beside a patrol; one embedding per frame, every state.

::

    ros2 run clip_state_recognition state_recognizer --ros-args \\
        -r image:=/head_camera/rgb/image_raw -p recognizers:="['/path/to/dir']"

A managed (``rclpy.lifecycle``) node. Unconfigured it serves its parameters, ``~/reload``
and ``~/recognize`` (both refusing with what to do) and ``/diagnostics``; ``configure`` loads
the model and the recognizers and creates the state publishers; ``activate`` subscribes the
camera and starts the inference thread; ``deactivate`` stops both (no frame reaches the
node, the state topics keep their latched values); ``cleanup`` frees the model (and empties
the CUDA cache) and destroys the state publishers; ``shutdown`` ends the process with status
0. With ``autostart`` (the default) it configures and activates itself at start-up, as a
plain node would.

Thin glue over the core (:mod:`clip_state_recognition.usecases.scoring`): an inference thread
takes an image from :mod:`~clip_state_recognition.ros.frame_source` whenever it is free
(every frame while it keeps up easily, else the newest; frames it has no time for are never
converted to Python; the topic's message type and publishers' reliability followed;
``max_rate_hz`` applied), decodes it with the shared decoder, embeds it
once, scores every recognizer with one matrix product, applies the optional stability filters
and publishes. The executor only serves services, parameters and timers. The parameter table
and its checks are in :mod:`~clip_state_recognition.ros.parameters`, every diagnostic message
is built by :mod:`~clip_state_recognition.ros.diagnostics`; the inference thread's loop is
:mod:`~clip_state_recognition.ros.inference_loop` (several cameras:
:mod:`~clip_state_recognition.ros.camera_loop`), recognizer loading
:mod:`~clip_state_recognition.usecases.recognizer_loading`.

Topics (``P`` is ``state_prefix``, default ``/state``):
  * ``P/<name>`` ``std_msgs/Bool``, reliable + transient local: late subscribers get the
    current state at once. ``P/<name>/score`` ``std_msgs/Float32``: the margin
    ``e - C_thre`` (with ``publish_scores``).
  * ``~/states`` ``diagnostic_msgs/DiagnosticArray``: one per processed frame, with the
    image's header; one status per recognizer (``name``; ``message`` ``true``/``false``;
    values ``state``, ``raw_state``, ``score``, ``threshold``, ``margin``).
  * ``/diagnostics``: lifecycle state, input and processed rates, dropped and bad frames,
    latency, model, device and every recognizer's last state, score and age; stale input is
    a warning. Frames the publisher sent but the node never processed count as dropped
    (from the publication sequence numbers, while the topic has one publisher), split into
    skipped while busy and lost in transport; high transport loss is a warning naming the
    cure.

Several cameras (``image_topics``, :mod:`~clip_state_recognition.usecases.cameras`): one
:mod:`~clip_state_recognition.ros.camera_inputs` source per camera; the inference thread
takes the newest frame of every camera that has one and embeds them in one forward pass,
each camera scored through its own stability filters. States go to ``P/<camera>/<name>``
(and ``.../score``); ``~/states`` statuses carry a ``camera`` value; ``/diagnostics`` has an
input status and the last decisions per camera; ``~/recognize`` answers with the next frame
of any camera, naming it; ``max_rate_hz`` is per camera.

Services (``std_srvs/Trigger``): ``~/recognize`` answers (JSON in ``message``) with every
state for the next decodable frame received after the request; ``~/reload`` re-reads the
recognizer files. Setting ``recognizers`` at run time reloads too; only new prompts are
encoded.

Encoders: which one the node builds from ``backend``, ``precision``, ``threads``,
``encoder_cache_dir`` and ``encoder_bundle`` is decided by
:mod:`~clip_state_recognition.usecases.encoder_setup` (a parity fallback is logged as a
warning and ``/diagnostics`` names the backend running). With ``backend`` ``triton`` no local
model is loaded: the inference thread connects through a
:class:`~clip_state_recognition.core.encoder_retry.RetryGate` (server down: a warning, retried
with backoff; unusable server: an error, not retried), then loads the recognizers for the
model the server serves; per frame, while the gate is closed or the server does not answer,
the frame is dropped (nothing queues) and ``/diagnostics`` turns to ERROR once no frame was
recognised for ``stale_input_s``; the same client recovers by itself.

Parameters: :data:`~clip_state_recognition.ros.parameters.PARAMETERS` (every one described
by ``ros2 param describe``; ``config/state_recognition.yaml`` lists them with their defaults),
plus ``stability.<name>.hysteresis`` and ``stability.<name>.consecutive_frames`` per
recognizer. Large raw frames on one host travel best through shared memory:
``config/fastdds_large_shm.xml``.

Exit status: 0 after Ctrl-C, SIGTERM or the shutdown transition; 2 when the node cannot
start (a bad parameter value; with ``autostart``, also no valid recognizer or a model that
cannot be loaded), with one fatal line naming the cause. Without ``autostart`` a failed
``configure`` is one error line and the node stays unconfigured.
"""

from __future__ import annotations

import argparse
import gc
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.task import Future
from rclpy.parameter import Parameter
from rclpy.utilities import remove_ros_args
from std_srvs.srv import Trigger

from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.recognizer_file import Recognizer
from clip_state_recognition.core.runtime_stats import RuntimeStats
from clip_state_recognition.core.stability import StateFilterBank
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.ros import diagnostics, parameters
from clip_state_recognition.ros.camera_inputs import (
    CameraInput,
    camera_inputs,
    camera_reports,
    close_outputs,
    keep_recognizers,
    open_outputs,
)
from clip_state_recognition.ros.camera_loop import CameraLoop
from clip_state_recognition.ros.fault_reports import FaultReporter
from clip_state_recognition.ros.frame_source import FrameSource
from clip_state_recognition.ros.frame_waiters import FrameWaiters
from clip_state_recognition.ros.inference_loop import InferenceLoop
from clip_state_recognition.ros.remote_encoder import RemoteEncoder
from clip_state_recognition.ros.state_publishers import StatePublishers
from clip_state_recognition.usecases.cameras import CameraBatchPipeline
from clip_state_recognition.usecases.encoder_setup import (
    EncoderSummary,
    build_local_embedder,
    check_options,
    encoder_summary,
)
from clip_state_recognition.usecases.recognizer_loading import (
    read_recognizers,
    recognizers_problem,
    reload_line,
    running_line,
)
from clip_state_recognition.usecases.scoring import (
    FramePipeline,
    RateLimiter,
    resolve_recognizer_paths,
)

NODE_NAME = "state_recognizer"
EXIT_STARTUP_FAILED = 2
WORKER_JOIN_S = 10.0
"""How long deactivation waits for the inference thread to finish its frame."""
SHUTDOWN_GRACE_S = 0.3
"""How long the executor keeps serving after the shutdown transition (its answer goes out)."""
SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE
ERROR = TransitionCallbackReturn.ERROR


class StateRecognizerNode(LifecycleNode):
    """Subscribes a camera, publishes every recognizer's state (see the module docstring).

    A managed node: constructed unconfigured (parameters, services and diagnostics only);
    :meth:`start` (``autostart``) or the lifecycle services configure and activate it.

    Raises:
        ClipStateError: at construction, when a parameter value is not allowed.
    """

    def __init__(self, **node_options: Any):
        super().__init__(NODE_NAME, **node_options)
        parameters.declare_node_parameters(self)
        self.autostart = bool(self.get_parameter("autostart").value)
        self._topic = self.resolve_topic_name(self._string("image_topic"))
        self._spec = parameters.model_spec(self)
        self._encoder_options = parameters.encoder_options(self)
        check_options(self._encoder_options)
        self._reliability = parameters.RELIABILITIES[parameters.choice(
            "image_reliability", self._string("image_reliability"),
            tuple(parameters.RELIABILITIES))]
        self._lock = threading.RLock()
        """Held while the model, the bank or the publishers are made, swapped or freed."""
        self._waiters = FrameWaiters()
        self._load_errors: list[str] = []
        self._stats = RuntimeStats()
        self._faults = FaultReporter(self.get_logger())
        self._limiter = RateLimiter(float(self.get_parameter("max_rate_hz").value))
        self._lifecycle_state = "unconfigured"
        self._embedder: Any | None = None
        self._summary: EncoderSummary | None = None
        self._remote = RemoteEncoder(self._encoder_options, install=self._install_remote,
                                     logger=self.get_logger(), faults=self._faults)
        self._pipeline: FramePipeline | CameraBatchPipeline | None = None
        self._state_outputs: StatePublishers | None = None
        self._worker: threading.Thread | None = None
        self._stopping = threading.Event()
        self._reporting_failures = True
        self.configure_error = ""
        """Why the last configuration failed (``""`` when it did not)."""
        self.finished = Future()
        """Done once the shutdown transition has run: the process may exit."""
        self._frames = FrameSource(self, self._topic, reliability=self._reliability,
                                   compressed=bool(self.get_parameter("compressed").value),
                                   stats=self._stats, limiter=self._limiter)
        self._cameras: tuple[CameraInput, ...] = camera_inputs(
            self, parameters.camera_topics(self), reliability=self._reliability,
            compressed=bool(self.get_parameter("compressed").value),
            max_rate_hz=self._limiter.max_rate_hz)
        """The cameras of ``image_topics`` (empty: the one camera of ``image_topic``)."""
        if self._cameras:
            self._topic = ", ".join(camera.topic for camera in self._cameras)
        self._camera_loop = CameraLoop(
            self._cameras, topic=self._topic, current=lambda: self._pipeline,
            waiters=self._waiters, remote=self._remote, faults=self._faults,
            context_ok=self.context.ok)
        self._frame_loop = InferenceLoop(
            self._frames, topic=self._topic,
            current=lambda: (self._pipeline, self._state_outputs), stats=self._stats,
            waiters=self._waiters, remote=self._remote, faults=self._faults,
            context_ok=self.context.ok)
        self._connect()

    # --- start-up -------------------------------------------------------------------------

    def _connect(self) -> None:
        """Create the diagnostics, services and timers (they serve in every state)."""
        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # One group per service: a pending ~/recognize never blocks frames or ~/reload.
        self.create_service(Trigger, "~/recognize", self._on_recognize,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_service(Trigger, "~/reload", self._on_reload,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_timer(1.0, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._parameters_changed)

    def start(self) -> None:
        """Configure and activate now (``autostart``), as a plain node starts.

        Raises:
            ClipStateError: configuration failed (no valid recognizer, model not loadable),
                with the cause; nothing was logged for it.
        """
        self._reporting_failures = False
        try:
            if self.trigger_configure() != SUCCESS:
                raise ClipStateError(self.configure_error or "configuration failed")
            if self.trigger_activate() != SUCCESS:
                raise ClipStateError(f"activation failed: {self.configure_error}")
        finally:
            self._reporting_failures = True

    def _string(self, name: str) -> str:
        return str(self.get_parameter(name).value)

    def _recognizer_paths(self, value: Any = None) -> list[Path]:
        values = self.get_parameter("recognizers").value if value is None else value
        return resolve_recognizer_paths(list(values or []),
                                        share_dir=parameters.share_directory())

    def _read_recognizers(self, paths: Sequence[Path], embedder: Any) -> list[Recognizer]:
        """Load the files, log one error per broken file; raise if none is valid."""
        load = read_recognizers(paths, embedder, error=self.get_logger().error,
                                warning=self.get_logger().warning)
        self._load_errors = load.rejected
        return load.require()

    def _load_model(self) -> Any:
        """The local embedder (torch is imported here, so that ``--help`` answers at once)."""
        options = self._encoder_options
        what = (f"encoder bundle {options.bundle}" if options.bundle is not None
                else f"model {self._spec.model_ref().describe()}")
        self.get_logger().info(f"loading {what} (backend {options.backend}, precision "
                               f"{options.precision}) ...")
        return build_local_embedder(self._spec, options, warn=self.get_logger().warning)

    # --- lifecycle transitions -----------------------------------------------------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the model and the recognizers, create the state publishers."""
        self.configure_error = ""
        try:
            with self._lock:
                self._configure()
        except ClipStateError as error:
            self._release_model()
            self.configure_error = str(error)
            if self._reporting_failures:
                self.get_logger().error(f"configure failed: {error}; fix it and configure "
                                        "again")
            return FAILURE
        except Exception as error:  # noqa: BLE001 - rclpy would swallow it unreported
            self._release_model()
            self.configure_error = f"{type(error).__name__}: {error}"
            self.get_logger().error(f"configure failed: {self.configure_error}")
            return FAILURE
        self._lifecycle_state = "inactive"
        return SUCCESS

    def _configure(self) -> None:
        self._remote.reset()
        if self._encoder_options.remote:
            self._state_outputs = self._make_state_outputs()
            self.get_logger().info(
                f"backend triton: no local model; connecting to "
                f"{self._encoder_options.triton_url} (model "
                f"'{self._encoder_options.triton_model}') once active")
            return
        embedder = self._load_model()
        recognizers = self._read_recognizers(self._recognizer_paths(), embedder)
        bank = RecognizerBank.build(recognizers, embedder)
        self._state_outputs = self._make_state_outputs()
        self._install(embedder, bank)

    def _make_state_outputs(self) -> StatePublishers:
        """The state publishers: one set, or with ``image_topics`` one set per camera."""
        prefix = self._string("state_prefix").rstrip("/") or "/state"
        publish_scores = bool(self.get_parameter("publish_scores").value)
        if not self._cameras:
            return StatePublishers(self, prefix=prefix, publish_scores=publish_scores)
        return open_outputs(self, self._cameras, prefix=prefix, publish_scores=publish_scores)

    def _install(self, embedder: Any, bank: RecognizerBank) -> None:
        """Start scoring with ``embedder`` and ``bank`` (under the lock)."""
        self._embedder = embedder
        self._summary = summary = encoder_summary(embedder, self._encoder_options)
        if self._cameras:
            self._pipeline = CameraBatchPipeline(
                embedder, bank, cameras=[camera.camera for camera in self._cameras])
        else:
            self._pipeline = FramePipeline(embedder, bank, filters=StateFilterBank())
        self._apply_recognizers(bank)
        self.get_logger().info(running_line(embedder, bank, summary))

    def _install_remote(self, client: Any) -> None:
        """Load the recognizers for the server's model and start scoring (inference thread)."""
        with self._lock:
            if self._state_outputs is None:
                return
            recognizers = self._read_recognizers(self._recognizer_paths(), client)
            bank = RecognizerBank.build(recognizers, client)
            self._remote.connected()
            self._install(client, bank)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Subscribe the camera and start the inference thread."""
        try:
            for source in self._sources():
                source.open()
        except Exception as error:  # noqa: BLE001 - reported, the node stays inactive
            self.configure_error = f"subscribing {self._topic}: {error}"
            self.get_logger().error(f"activate failed: {self.configure_error}")
            return FAILURE
        self._stopping = threading.Event()
        self._worker = threading.Thread(
            target=self._camera_loop.run if self._cameras else self._frame_loop.run,
            args=(self._stopping,), name="inference", daemon=True)
        self._lifecycle_state = "active"
        self._worker.start()
        self.get_logger().info(f"active: recognising frames from {self._topic}")
        return SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the inference thread and unsubscribe; the latched states stay."""
        self._deactivate()
        self.get_logger().info(f"inactive: not taking frames from {self._topic}")
        return SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Free the model (and its CUDA memory) and destroy the state publishers."""
        self._release_model()
        self.get_logger().info("unconfigured: model freed")
        return SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop and free everything; the process then exits 0."""
        self._deactivate()
        self._release_model()
        self._lifecycle_state = "finalized"
        if not self.finished.done():
            self.finished.set_result(True)
        return SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """After a failed transition: stop and free everything, back to unconfigured."""
        self._deactivate()
        self._release_model()
        return SUCCESS

    def _deactivate(self) -> None:
        self._lifecycle_state = ("inactive" if self._state_outputs is not None
                                 else "unconfigured")
        self._stop_worker()
        for source in self._sources():
            source.close()
        self._waiters.release_all()

    def _sources(self) -> list[FrameSource]:
        """The frame sources this node subscribes when active (one per camera)."""
        return [camera.frames for camera in self._cameras] if self._cameras else [self._frames]

    def _stop_worker(self) -> None:
        self._stopping.set()
        worker, self._worker = self._worker, None
        if worker is not None and worker.is_alive() and threading.current_thread() is not worker:
            worker.join(timeout=WORKER_JOIN_S)

    def _release_model(self) -> None:
        """Drop the pipeline, the model and the publishers; empty the CUDA cache if used."""
        with self._lock:
            on_cuda = str(getattr(self._embedder, "device", "cpu")).startswith("cuda")
            close_outputs(self._cameras)
            if self._state_outputs is not None:
                self._state_outputs.destroy()
            self._state_outputs = None
            self._pipeline = None
            self._embedder = None
            self._summary = None
            self._stats.forget_recognizers_except(())
            self._lifecycle_state = "unconfigured"
        gc.collect()
        if on_cuda:
            import torch

            torch.cuda.empty_cache()

    # --- recognizers, publishers and stability ----------------------------------------------

    def _apply_recognizers(self, bank: RecognizerBank) -> None:
        """Make the outputs and stability parameters of ``bank`` and start scoring with it."""
        pipeline, outputs = self._pipeline, self._state_outputs
        if pipeline is None or outputs is None:
            return
        parameters.declare_stability_parameters(self, bank.names,
                                                report=self.get_logger().error)
        if self._cameras:
            keep_recognizers(self._cameras, bank.names)
        else:
            outputs.keep(bank.names)
        pipeline.swap_bank(bank)
        self._configure_stability(pipeline)
        self._stats.forget_recognizers_except(bank.names)

    def _configure_stability(self, pipeline: FramePipeline | CameraBatchPipeline) -> None:
        """Apply the stability parameters (under the pipeline's lock, between two frames)."""
        default, overrides = parameters.stability_settings(self, pipeline.bank.names)
        pipeline.configure_stability(default, overrides)

    def reload(self, value: Any = None) -> tuple[bool, str]:
        """Re-read the recognizer files; returns ``(success, message)`` for a service answer."""
        with self._lock:
            pipeline, embedder = self._pipeline, self._embedder
            if pipeline is None and self._state_outputs is not None:
                return False, (f"{self.get_fully_qualified_name()} is waiting for the encoder "
                               f"server {self._encoder_options.triton_url}: recognizers load "
                               "once it answers")
            if pipeline is None or embedder is None:
                return False, (f"{self.get_fully_qualified_name()} is unconfigured: no model "
                               "to load recognizers for; configure it first (ros2 lifecycle "
                               f"set {self.get_fully_qualified_name()} configure)")
            paths = self._recognizer_paths(value)
            try:
                recognizers = self._read_recognizers(paths, embedder)
                before = getattr(embedder, "prompts_encoded", 0)
                bank = RecognizerBank.build(recognizers, embedder)
            except ClipStateError as error:
                kept = ", ".join(pipeline.bank.names)
                return False, f"reload failed, still running {kept}: {error}"
            encoded = getattr(embedder, "prompts_encoded", 0) - before
            self._apply_recognizers(bank)
        message = reload_line(bank, encoded=encoded, rejected=self._load_errors)
        self.get_logger().info(message)
        return True, message

    def _validate_parameters(self, changed: list[Parameter]) -> SetParametersResult:
        for parameter in changed:
            problem = parameters.check_change(
                parameter, self.describe_parameter(parameter.name)
                if self.has_parameter(parameter.name) else None,
                recognizers_problem=self._recognizers_problem)
            if problem:
                return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    def _recognizers_problem(self, values: list[str]) -> str | None:
        """Why a new ``recognizers`` value would load nothing (``None``: it loads).

        Unconfigured, there is no model to check against: configuration checks the files.
        """
        embedder = getattr(self, "_embedder", None)
        if embedder is None:
            return None
        return recognizers_problem(self._recognizer_paths(values), embedder)

    def _parameters_changed(self, changed: list[Parameter]) -> None:
        if not hasattr(self, "_frames"):
            return
        names = {parameter.name for parameter in changed}
        if "max_rate_hz" in names:
            rate = float(self.get_parameter("max_rate_hz").value)
            for limiter in [self._limiter, *(camera.limiter for camera in self._cameras)]:
                limiter.max_rate_hz = rate
        pipeline = self._pipeline
        if pipeline is None:
            return
        if any(parameters.is_stability_parameter(name) for name in names):
            self._configure_stability(pipeline)
        if "recognizers" in names:
            success, message = self.reload()
            if not success:
                self.get_logger().error(message)

    # --- services ---------------------------------------------------------------------------

    def _not_active(self) -> str | None:
        """Why ``~/recognize`` cannot answer now (``None`` while active)."""
        state = self._lifecycle_state
        if state == "active":
            return None
        name = self.get_fully_qualified_name()
        steps = "activate" if state == "inactive" else "configure, then activate"
        return (f"{name} is {state}: it takes no frames; {steps} it first "
                f"(ros2 lifecycle set {name} {steps.split(',')[0]})")

    def _on_recognize(self, request: Trigger.Request, response: Trigger.Response
                      ) -> Trigger.Response:
        refusal = self._not_active()
        if refusal is not None:
            response.success, response.message = False, refusal
            return response
        timeout = float(self.get_parameter("recognize_timeout_s").value)
        answer = self._waiters.wait(
            after_sequence=(self._camera_loop.batches if self._cameras
                            else self._frames.sequence),
            timeout_s=timeout)
        response.success = answer is not None
        response.message = answer if answer is not None else (self._not_active() or (
            f"no decodable frame on {self._topic} within {timeout:g} s; is the camera "
            "publishing?"))
        return response

    def _on_reload(self, request: Trigger.Request, response: Trigger.Response
                   ) -> Trigger.Response:
        response.success, response.message = self.reload()
        return response

    def _publish_diagnostics(self) -> None:
        pipeline, embedder, summary = self._pipeline, self._embedder, self._summary
        report = None
        if pipeline is not None and embedder is not None and summary is not None:
            report = diagnostics.model_report(embedder, pipeline.bank, summary,
                                              rejected=self._load_errors)
        stamp, stale_after_s = self.get_clock().now().to_msg(), float(
            self.get_parameter("stale_input_s").value)
        if self._cameras:
            self._diagnostics.publish(diagnostics.cameras_diagnostics(
                camera_reports(self._cameras, time.monotonic()), report, stamp=stamp,
                node_name=self.get_name(), stale_after_s=stale_after_s,
                lifecycle_state=self._lifecycle_state))
            return
        self._diagnostics.publish(diagnostics.node_diagnostics(
            self._stats.snapshot(time.monotonic()), report, stamp=stamp,
            node_name=self.get_name(), topic=self._topic,
            message_type=self._frames.message_type, stale_after_s=stale_after_s,
            lifecycle_state=self._lifecycle_state, reliability=self._frames.reliability,
            encoder=self._remote.health(configured=self._state_outputs is not None)))

    # --- shutdown ---------------------------------------------------------------------------

    def stop(self) -> None:
        """Stop the inference thread and release any waiting service call."""
        self._stop_worker()
        self._waiters.release_all()

    def destroy_node(self) -> None:
        """Stop inference, then destroy the node's entities."""
        if hasattr(self, "_frames"):
            self.stop()
        super().destroy_node()


def spin_until_finished(node: StateRecognizerNode, executor: MultiThreadedExecutor) -> None:
    """Serve until the shutdown transition (then a moment more, so its answer goes out)."""
    executor.spin_until_future_complete(node.finished)
    if not node.finished.done():
        return
    deadline = time.monotonic() + SHUTDOWN_GRACE_S
    while rclpy.ok(context=node.context) and (left := deadline - time.monotonic()) > 0:
        executor.spin_once(timeout_sec=left)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the node until Ctrl-C, SIGTERM or its shutdown transition; the exit status."""
    arguments = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog=NODE_NAME, description="Publish robot states recognised by CLIP from a camera. "
        "A managed (lifecycle) node; with autostart (the default) it configures and "
        "activates itself. Configure with ROS parameters: --ros-args -r image:=/camera/topic "
        "-p recognizers:=[...]")
    parser.parse_args(remove_ros_args(args=arguments)[1:])
    rclpy.init(args=arguments)
    node: StateRecognizerNode | None = None
    status = 0
    try:
        node = StateRecognizerNode()
        if node.autostart:
            node.start()
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        spin_until_finished(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        status = 0
    except (ClipStateError, NameValidationException, ParameterException) as error:
        if rclpy.ok():
            rclpy.logging.get_logger(NODE_NAME).fatal(f"cannot start: {error}")
            status = EXIT_STARTUP_FAILED
    except Exception:
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
