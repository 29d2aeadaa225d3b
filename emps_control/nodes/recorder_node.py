"""``recorder`` node: record topics into rosbag2 (MCAP) bags, as ``ros2 bag record -s mcap`` does.

Discovers each topic's type and QoS, subscribes raw, serves ``~/stop`` and ``~/next_bag``;
taking, bags in turn, loss counting and the drain are :mod:`emps_control.recording`'s. What it
guarantees, its parameters and services: doc/nodes/recorder.md.
"""

from __future__ import annotations

import pathlib
import time

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future
from std_srvs.srv import Trigger

from emps_control.bag import BagError, BagWriter, default_bag_path, message_definition
from emps_control.config import node_schema
from emps_control.nodes.parameters import PARAMETER_ERRORS, declare_parameters, node_defaults
from emps_control.nodes.process import (
    declare_executor_parameter,
    quiet_on_shutdown,
    run_node,
    spin_until_shutdown,
)
from emps_control.nodes.qos import SERVICE_QOS, subscription_qos
from emps_control.nodes.raw_subscription import RawSubscription
from emps_control.recording import Bag, Recording, RecordingError, Source, message_class
from emps_plant_sim.checks import ParameterError

NODE_NAME = "recorder"
SCHEMA = node_schema(NODE_NAME)
DISCOVERY_PERIOD = 0.1
STOP_EXIT_DELAY = 0.5
SIGNAL_DRAIN = (0.2, 0.5)   # s: quiet and timeout of the drain after a signal (exit within 1 s)


class RecorderParamError(ParameterError):
    """A recorder parameter breaks a rule of its schema."""

    owner = "recorder"


class RecorderError(RuntimeError):
    """The recorder cannot start or continue; the message is meant for the user."""


class RecorderNode(Node):
    """Subscribe to the configured topics once they have publishers, and write every message."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        try:   # before the bag folder is created: a bad value leaves nothing behind
            self.executor_name = declare_executor_parameter(self)
        except ValueError as exc:
            raise RecorderError(str(exc)) from None
        defaults = node_defaults(SCHEMA, RecorderError)
        declare_parameters(self, SCHEMA, defaults, RecorderParamError)
        param = self.get_parameter
        self.topics = [t for t in param("topics").value if t]
        if not self.topics:
            raise RecorderError("parameter 'topics' is empty: nothing to record")
        self.queue_depth = int(param("queue_depth").value)
        self.discovery_timeout = float(param("discovery_timeout").value)
        self.drain = (float(param("drain_quiet").value), float(param("drain_timeout").value))
        self.done = Future()
        self.exit_code = 0
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._started = time.monotonic()
        self._warned_missing = False
        self._warned: set[str] = set()     # topics warned about (several types, a first gap)
        self.bag: Bag | None = None        # the bag being written, else the last one
        self._closed_now: list[Bag] = []   # finalised by destroy_node, logged in the teardown
        writer = self._open_writer()
        self.recording = None
        try:
            self._start(writer)
        except BaseException:   # whatever it is: leave a finalised (empty) bag
            if self.recording is None:
                writer.close()
            else:
                self.recording.shutdown(0.0, 0.0)
            raise

    def _open_writer(self) -> BagWriter:
        output_dir = str(self.get_parameter("output_dir").value) or str(default_bag_path())
        try:
            return BagWriter(output_dir, chunk_size=int(self.get_parameter("chunk_size").value))
        except BagError as exc:
            raise RecorderError(str(exc)) from None

    def _start(self, writer: BagWriter) -> None:
        """Discover, take, log and serve (apart, so that any failure closes the bag)."""
        # fully qualified, remapped name (what the graph and the bag show) -> requested name
        self._pending: dict[str, str] = {}
        for name in self.topics:
            self._pending.setdefault(self.resolve_topic_name(name), name)
        self.get_logger().info(
            f"recording to {writer.path}; waiting for publishers of {', '.join(self._pending)}")
        self.recording = Recording(writer, self.get_clock(),
                                   float(self.get_parameter("flush_period").value),
                                   lambda text: self._fail(text, False), self._on_gap,
                                   self._log_finalised)
        self.bag = self.recording.bag
        self._discovery_timer = self.create_timer(DISCOVERY_PERIOD, self._discover,
                                                  clock=self._steady)
        progress_period = float(self.get_parameter("progress_period").value)
        if progress_period > 0:
            self.create_timer(progress_period, self._log_progress, clock=self._steady)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_service(Trigger, "~/stop", self._on_stop, qos_profile=SERVICE_QOS)
        self.create_service(Trigger, "~/next_bag", self._on_next_bag, qos_profile=SERVICE_QOS)
        self._discover()

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """``output_dir`` (the next bag's) must not exist: bags are never overwritten."""
        for parameter in parameters:
            path = pathlib.Path(str(parameter.value))
            if parameter.name == "output_dir" and parameter.value \
                    and (path.exists() or path.is_symlink()):
                return SetParametersResult(successful=False, reason=(
                    f"output_dir {parameter.value} exists already; choose a new one"))
        return SetParametersResult(successful=True)

    @quiet_on_shutdown
    def _discover(self) -> None:
        for resolved, requested in list(self._pending.items()):
            infos = self.get_publishers_info_by_topic(resolved)
            if infos:
                self._subscribe(requested, resolved, infos)
        if not self._pending:
            self._discovery_timer.cancel()
            self.get_logger().info("all topics found")
        elif (not self._warned_missing
              and time.monotonic() - self._started > self.discovery_timeout):
            self._warned_missing = True
            self.get_logger().warning(
                f"no publisher after {self.discovery_timeout:g} s for "
                f"{', '.join(self._pending)}; recording them once they appear")

    def _subscribe(self, requested: str, resolved: str, infos: list) -> None:
        types = sorted({info.topic_type for info in infos})
        type_name = types[0]
        if len(types) > 1 and resolved not in self._warned:
            self._warned.add(resolved)
            self.get_logger().warning(f"{resolved} has publishers of several types {types}; "
                                      f"recording {type_name}")
        offers = [info.qos_profile for info in infos if info.topic_type == type_name]
        del self._pending[resolved]
        try:
            msg_class = message_class(type_name)
            message_definition(type_name)
        except (ImportError, AttributeError, ValueError, BagError) as exc:
            # A type this install does not know: skip the topic, keep recording the others.
            self.get_logger().error(f"cannot record {resolved} [{type_name}]: {exc}")
            return
        type_hash = str(next(i for i in infos if i.topic_type == type_name).topic_type_hash)
        qos = subscription_qos(offers, self.queue_depth)
        # With the requested name: rcl expands and remaps it to `resolved` itself.
        subscription = RawSubscription(self, msg_class, requested, qos)
        try:
            self.recording.add(resolved, Source(
                subscription, type_name, offers, None if type_hash == "INVALID" else type_hash,
                len(infos)))
        except BagError as exc:
            subscription.destroy()
            self._fail(str(exc))
            return
        policies = (qos.reliability.name, qos.history.name, qos.durability.name)
        self.get_logger().info(f"recording {resolved} [{type_name}] ({', '.join(policies).lower()}"
                               f", {len(offers)} publisher(s))")

    def _on_gap(self, topic: str, missing: int, seq: int, bag: Bag) -> None:
        """Warn at once (from the take thread) that a topic skipped sequence numbers."""
        first = topic not in self._warned
        self._warned.add(topic)
        self.get_logger().warning(
            f"{topic}: {missing} sample(s) lost before sequence number {seq} "
            f"({bag.tallies[topic].lost} lost on this topic in {bag.path})",
            throttle_duration_sec=0.0 if first else 1.0)

    def _log_finalised(self, bag: Bag, logger=None) -> None:
        logger = logger or self.get_logger()
        (logger.info if bag.complete() else logger.error)(
            f"bag {bag.path} finalised: {bag.summary()}")

    @quiet_on_shutdown
    def _log_progress(self) -> None:
        if self.recording is None or self.recording.bag is None:
            return
        waiting = f"; waiting for {', '.join(self._pending)}" if self._pending else ""
        self.get_logger().info(f"recorded {self.recording.bag.summary()}{waiting}")

    def finalise(self, log: bool = True) -> bool:
        """Drain and finalise the bag being written, whether one was (``log=False``: no ROS)."""
        if self.recording is None or self.recording.bag is None:
            return False
        bag = self.recording.stop(*self.drain)
        if log and bag is not None:
            self._log_finalised(bag)
        return bag is not None

    def _fail(self, message: str, finalise: bool = True) -> None:
        """End the node with exit code 1 (the take thread's errors: it cannot finalise)."""
        self.get_logger().error(f"{message}; stopping")
        self.exit_code = 1
        try:
            if finalise:
                self.finalise()
        except BagError as exc:
            self.get_logger().error(str(exc))
        if not self.done.done():
            self.done.set_result(1)

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response):
        try:
            finalised = self.finalise()
        except BagError as exc:
            self._fail(str(exc))
            response.success = False
            response.message = str(exc)
            return response
        response.success = finalised and self.bag.complete()
        state = "finalised" if finalised else "already finalised"
        response.message = f"bag {self.bag.path} {state}: {self.bag.summary()}"
        if self.get_parameter("exit_on_stop").value and not self.done.done():
            # Leave time for the response to reach the client before the process exits.
            self.create_timer(STOP_EXIT_DELAY, lambda: self.done.done() or self.done.set_result(0),
                              clock=self._steady)
        return response

    def _on_next_bag(self, request: Trigger.Request, response: Trigger.Response):
        """Cut the bag being written (finalised once drained) and record into ``output_dir``."""
        try:
            new, old = self.recording.next_bag(self._open_writer, *self.drain)
        except (RecorderError, RecordingError, BagError) as exc:
            response.success, response.message = False, f"{exc}; nothing changed"
            return response
        self.bag = new
        response.success, response.message = True, f"recording to {new.path}" + (
            f"; {old.path} cut, finalised once every topic has drained" if old else "")
        self.get_logger().info(response.message)
        return response

    def destroy_node(self) -> None:
        """Drain (bounded, a signal), stop taking, destroy the subscriptions, then the node."""
        if self.recording is not None:
            self._closed_now = self.recording.shutdown(*SIGNAL_DRAIN)
            self.recording.destroy_subscriptions()
        super().destroy_node()


def _spin(node: RecorderNode) -> int:
    """Take messages until ``node.done`` (stop service, error) or shutdown."""
    spin_until_shutdown(node, node.executor_name, node.done)
    return node.exit_code


def _teardown(node: RecorderNode, code: int) -> int:
    """Drain (taking still works after a signal), destroy the node, log the bags finalised."""
    # Log after destroying: after a signal the context is shut down, and the node's logger
    # would try to publish to /rosout.
    logger = rclpy.logging.get_logger(node.get_logger().name)
    try:
        node.destroy_node()
    except BagError as exc:
        logger.error(str(exc))
        return 1
    for bag in node._closed_now:
        node._log_finalised(bag, logger)
    return code or node.exit_code


def main(args=None) -> int:
    """Run the recorder until Ctrl-C, SIGTERM, ``~/stop`` or shutdown; return the exit code."""
    return run_node(RecorderNode, NODE_NAME, (RecorderError, *PARAMETER_ERRORS), args, spin=_spin,
                    teardown=_teardown)


if __name__ == "__main__":
    raise SystemExit(main())
