"""``state_recognizer``: the live node beside a patrol; one embedding per frame, every state.

A managed (``rclpy.lifecycle``) node, as the README's "The node" section describes; while
unconfigured it serves parameters, ``/diagnostics`` and services that refuse with what to do.
"""

from __future__ import annotations

import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.task import Future
from std_srvs.srv import Trigger

from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.ros import diagnostics, parameters
from clip_state_recognition.ros.fault_reports import FaultReporter
from clip_state_recognition.ros.frame_source import FrameSource
from clip_state_recognition.ros.state_publishers import FrameWaiters
from clip_state_recognition.ros.recognition import InferenceLoop, RecognitionSlot
from clip_state_recognition.usecases.encoder_setup import check_options

NODE_NAME = "state_recognizer"
SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE


class StateRecognizerNode(LifecycleNode):
    """Subscribes the cameras, publishes every recognizer's state (see the module docstring)."""

    def __init__(self, **node_options: Any):
        super().__init__(NODE_NAME, **node_options)
        parameters.declare_node_parameters(self)
        self.autostart = bool(self.get_parameter("autostart").value)
        options = parameters.encoder_options(self)
        check_options(options)
        reliability = parameters.RELIABILITIES[parameters.choice(
            "image_reliability", str(self.get_parameter("image_reliability").value),
            tuple(parameters.RELIABILITIES))]
        compressed = bool(self.get_parameter("compressed").value)
        max_rate_hz = float(self.get_parameter("max_rate_hz").value)
        self._sources = [FrameSource(
            self, camera=camera.camera, topic=self.resolve_topic_name(camera.topic),
            reliability=reliability, compressed=compressed, max_rate_hz=max_rate_hz)
            for camera in parameters.camera_topics(self)]
        self._topic = ", ".join(source.topic for source in self._sources)
        self._waiters = FrameWaiters()
        faults = FaultReporter(self.get_logger())
        self._lifecycle_state = "unconfigured"
        self._reporting_failures = True
        self.configure_error = ""  # why the last configuration failed
        self.finished = Future()  # done once the shutdown transition ran: the process may exit
        self._slot = RecognitionSlot(self, spec=parameters.model_spec(self), options=options,
                                     sources=self._sources, faults=faults)
        self._loop = InferenceLoop(self._sources, current=self._slot.current, faults=faults,
                                   waiters=self._waiters, context_ok=self.context.ok)
        # Diagnostics, services and timers serve in every state.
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
        """Configure and activate now (``autostart``); a failure raises its (unlogged) cause."""
        self._reporting_failures = False
        try:
            if self.trigger_configure() != SUCCESS:
                raise ClipStateError(self.configure_error or "configuration failed")
            if self.trigger_activate() != SUCCESS:
                raise ClipStateError(f"activation failed: {self.configure_error}")
        finally:
            self._reporting_failures = True

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the model and the recognizers, create the state publishers."""
        self.configure_error = ""
        try:
            self._slot.configure()
        except ClipStateError as error:
            self.configure_error = str(error)
            if self._reporting_failures:
                self.get_logger().error(f"configure failed: {error}; fix it and configure again")
            return FAILURE
        except Exception as error:  # rclpy would swallow it unreported
            self.configure_error = f"{type(error).__name__}: {error}"
            self.get_logger().error(f"configure failed: {self.configure_error}")
            return FAILURE
        self._lifecycle_state = "inactive"
        return SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Subscribe the camera and start the inference thread."""
        try:
            for source in self._sources:
                source.open()
        except Exception as error:  # reported, the node stays inactive
            self.configure_error = f"subscribing {self._topic}: {error}"
            self.get_logger().error(f"activate failed: {self.configure_error}")
            return FAILURE
        self._lifecycle_state = "active"
        self._loop.start()
        self.get_logger().info(f"active: recognising frames from {self._topic}")
        return SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the inference thread and unsubscribe; the latched states stay."""
        self._deactivate()
        self.get_logger().info(f"inactive: not taking frames from {self._topic}")
        return SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Free the model (and its CUDA memory) and destroy the state publishers."""
        self._release()
        self.get_logger().info("unconfigured: model freed")
        return SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop and free everything; the process then exits 0."""
        self._deactivate()
        self._release()
        self._lifecycle_state = "finalized"
        if not self.finished.done():
            self.finished.set_result(True)
        return SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """After a failed transition: stop and free everything, back to unconfigured."""
        self._deactivate()
        self._release()
        return SUCCESS

    def _deactivate(self) -> None:
        self._lifecycle_state = "inactive" if self._slot.configured else "unconfigured"
        self.stop()
        for source in self._sources:
            source.close()

    def _release(self) -> None:
        self._slot.release()
        self._lifecycle_state = "unconfigured"

    def _validate_parameters(self, changed: list[Parameter]) -> SetParametersResult:
        for parameter in changed:
            if problem := parameters.check_change(
                    parameter, self.describe_parameter(parameter.name)
                    if self.has_parameter(parameter.name) else None,
                    recognizers_problem=self._slot.recognizers_problem):
                return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    def _parameters_changed(self, changed: list[Parameter]) -> None:
        names = {parameter.name for parameter in changed}
        if "max_rate_hz" in names:
            rate = float(self.get_parameter("max_rate_hz").value)
            for source in self._sources:
                source.limiter.max_rate_hz = rate
        if any(parameters.is_stability_parameter(name) for name in names):
            self._slot.configure_stability()
        if names & set(parameters.REUSE_PARAMETERS):
            self._slot.configure_reuse()
        if "recognizers" in names and self._slot.pipeline is not None:
            success, message = self._slot.reload()
            if not success:
                self.get_logger().error(message)

    def _not_active(self) -> str | None:
        state = self._lifecycle_state
        if state == "active":
            return None
        name = self.get_fully_qualified_name()
        steps = "activate" if state == "inactive" else "configure, then activate"
        return (f"{name} is {state}: it takes no frames; {steps} it first "
                f"(ros2 lifecycle set {name} {steps.split(',')[0]})")

    def _on_recognize(self, request: Trigger.Request, response: Trigger.Response
                      ) -> Trigger.Response:
        if (refusal := self._not_active()) is not None:
            response.success, response.message = False, refusal
            return response
        timeout = float(self.get_parameter("recognize_timeout_s").value)
        answer = self._waiters.wait(after_sequence=self._loop.sequence, timeout_s=timeout)
        response.success = answer is not None
        response.message = answer if answer is not None else (self._not_active() or (
            f"no decodable frame on {self._topic} within {timeout:g} s; is the camera "
            "publishing?"))
        return response

    def _on_reload(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self._slot.reload()
        return response

    def _publish_diagnostics(self) -> None:
        report, stamp = self._slot.model_report(), self.get_clock().now().to_msg()
        stale_after_s, now = float(self.get_parameter("stale_input_s").value), time.monotonic()
        encoder = self._slot.remote.health(configured=self._slot.configured, last_processed=max(
            (source.stats.last_processed or 0.0 for source in self._sources), default=None))
        cameras = [diagnostics.CameraReport(
            camera=source.camera, topic=source.topic, snapshot=source.stats.snapshot(now),
            message_type=source.message_type, reliability=source.reliability)
            for source in self._sources]
        self._diagnostics.publish(diagnostics.node_diagnostics(
            cameras, report, stamp=stamp, node_name=self.get_name(), stale_after_s=stale_after_s,
            lifecycle_state=self._lifecycle_state, encoder=encoder))

    def stop(self) -> None:
        """Stop the inference thread and release any waiting service call."""
        self._loop.stop()
        self._waiters.release_all()

    def destroy_node(self) -> None:
        """Stop inference, then destroy the node's entities."""
        if hasattr(self, "_loop"):
            self.stop()
        super().destroy_node()

