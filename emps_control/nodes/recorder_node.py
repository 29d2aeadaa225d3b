"""``recorder`` node: record topics into a rosbag2 (MCAP) bag, as ``ros2 bag record -s mcap`` does.

There is no rosbag2 in the wheel-based install. This node discovers each topic's type and its
publishers' QoS from the graph, subscribes with ``raw=True`` (the CDR bytes are stored as they
come, nothing is deserialised) and writes them with :class:`emps_control.bag.BagWriter`: log time
is the receive time on the node's clock (sim time with ``use_sim_time``, 0 until the first clock
message), publish time the message's header stamp when it has one. Subscriptions are keep-last
(``queue_depth``), reliable / transient-local only if all publishers offer it. The bag is
finalised on SIGINT, SIGTERM, external shutdown and the ``~/stop`` service; an unusable
``output_dir`` is an error at start (exit code 1), not mid-run.
"""

from __future__ import annotations

import functools
import importlib
import time

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.task import Future
from std_srvs.srv import Trigger

from emps_control.bag import (
    BagError,
    BagWriter,
    default_bag_path,
    message_definition,
)
from emps_control.nodes.common import (
    PARAMETER_ERRORS,
    Spec,
    declare_executor_parameter,
    declare_parameters,
    node_defaults,
    quiet_on_shutdown,
    run_node,
    spin_until_shutdown,
)

NODE_NAME = "recorder"
CONFIG = "recorder"
PARAMETERS = {
    "topics": Spec("Topics to record. Relative names resolve in the node's namespace and "
                   "remaps apply; each type is discovered from the topic's publishers."),
    "output_dir": Spec("Bag directory to create; must not exist. Empty: "
                       "bags/<YYYY_MM_DD-HH_MM_SS> in the working directory."),
    "discovery_timeout": Spec("Seconds to wait for the publishers of all topics before warning "
                              "about the missing ones; a topic whose publisher appears later "
                              "is still recorded.", 0.0, 3600.0),
    "queue_depth": Spec("Subscription keep-last depth; deep so that bursts in lockstep are not "
                        "dropped.", 1, 100000),
    "chunk_size": Spec("MCAP chunk size in bytes; a chunk goes to disk when full, so a crash "
                       "loses at most the chunk in progress.", 1024, 64 * 1024 * 1024),
    "flush_period": Spec("Also close the chunk in progress at least this often (s, steady "
                         "time), so a crash loses at most this much; 0 disables.", 0.0, 3600.0),
    "progress_period": Spec("Log the message counts this often (s, steady time); 0 disables.",
                            0.0, 3600.0),
    "exit_on_stop": Spec("Exit (code 0) shortly after ~/stop has finalised the bag.",
                         read_only=False),
}
DISCOVERY_PERIOD = 0.1
STOP_EXIT_DELAY = 0.5


class RecorderError(RuntimeError):
    """The recorder cannot start or continue; the message is meant for the user."""


def _message_class(type_name: str):
    pkg, sub, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)


def subscription_qos(offers: list, depth: int) -> QoSProfile:
    """Return a QoS that connects to all offering publishers, as rosbag2 adapts it.

    Reliable / transient-local only if every publisher offers it (else best-effort / volatile,
    which match everybody); keep-last with a deep queue so lockstep bursts are not dropped.
    """
    reliable = all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class RecorderNode(Node):
    """Subscribe to the configured topics once they have publishers, and write every message."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        try:   # before the bag folder is created: a bad value leaves nothing behind
            self.executor_name = declare_executor_parameter(self)
        except ValueError as exc:
            raise RecorderError(str(exc)) from None
        self._declare_parameters()
        param = self.get_parameter
        self.topics = [t for t in param("topics").value if t]
        if not self.topics:
            raise RecorderError("parameter 'topics' is empty: nothing to record")
        self.queue_depth = int(param("queue_depth").value)
        self.discovery_timeout = float(param("discovery_timeout").value)
        output_dir = str(param("output_dir").value) or str(default_bag_path())
        self.done = Future()
        self.exit_code = 0
        self._recorded_subs: dict[str, object] = {}
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._started = time.monotonic()
        self._warned_missing = False
        self._warned_types: set[str] = set()
        try:
            self.writer = BagWriter(output_dir, chunk_size=int(param("chunk_size").value))
        except BagError as exc:
            raise RecorderError(str(exc)) from None
        try:
            self._start()
        except BaseException:   # whatever it is: leave a finalised (empty) bag
            self.writer.close()
            raise

    def _start(self) -> None:
        """Discover, flush, log and serve ~/stop (apart, so that any failure closes the bag)."""
        # fully qualified, remapped name (what the graph and the bag show) -> requested name
        self._pending: dict[str, str] = {}
        for name in self.topics:
            self._pending.setdefault(self.resolve_topic_name(name), name)
        self.get_logger().info(
            f"recording to {self.writer.path}; waiting for publishers of "
            f"{', '.join(self._pending)}")
        self._discovery_timer = self.create_timer(DISCOVERY_PERIOD, self._discover,
                                                  clock=self._steady)
        flush_period = float(self.get_parameter("flush_period").value)
        if flush_period > 0:
            self.create_timer(flush_period, self._flush, clock=self._steady)
        progress_period = float(self.get_parameter("progress_period").value)
        if progress_period > 0:
            self.create_timer(progress_period, self._log_progress, clock=self._steady)
        self.create_service(Trigger, "~/stop", self._on_stop)
        self._discover()

    def _declare_parameters(self) -> None:
        defaults = node_defaults(CONFIG, NODE_NAME, PARAMETERS, RecorderError)
        declare_parameters(self, defaults, PARAMETERS, Spec(f"see config/{CONFIG}.yaml"))

    # -- discovery ------------------------------------------------------------------------

    @quiet_on_shutdown
    def _discover(self) -> None:
        if self.writer.closed:
            return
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
        if len(types) > 1 and resolved not in self._warned_types:
            self._warned_types.add(resolved)
            self.get_logger().warning(f"{resolved} has publishers of several types {types}; "
                                      f"recording {type_name}")
        offers = [info for info in infos if info.topic_type == type_name]
        try:
            msg_class = _message_class(type_name)
            message_definition(type_name)
        except (ImportError, AttributeError, ValueError, BagError) as exc:
            # A type this install does not know: skip the topic, keep recording the others.
            del self._pending[resolved]
            self.get_logger().error(f"cannot record {resolved} [{type_name}]: {exc}")
            return
        type_hash = str(offers[0].topic_type_hash)
        try:
            self.writer.add_topic(
                resolved,
                type_name,
                offered_qos_profiles=[info.qos_profile for info in offers],
                type_hash=None if type_hash == "INVALID" else type_hash,
            )
        except BagError as exc:
            self._fail(str(exc))
            return
        qos = subscription_qos([info.qos_profile for info in offers], self.queue_depth)
        # Subscribe with the requested name: rcl expands and remaps it to `resolved` itself.
        self._recorded_subs[resolved] = self.create_subscription(
            msg_class, requested, functools.partial(self._on_message, resolved), qos, raw=True)
        del self._pending[resolved]
        self.get_logger().info(
            f"recording {resolved} [{type_name}] ({qos.reliability.name.lower()}, "
            f"{qos.durability.name.lower()}, {len(offers)} publisher(s))")

    # -- recording ------------------------------------------------------------------------

    @quiet_on_shutdown
    def _on_message(self, topic: str, data: bytes) -> None:
        if self.writer.closed:
            return
        try:
            self.writer.write(topic, data, self.get_clock().now().nanoseconds)
        except BagError as exc:
            self._fail(str(exc))

    @quiet_on_shutdown
    def _flush(self) -> None:
        if self.writer.closed:
            return
        try:
            self.writer.flush()
        except BagError as exc:
            self._fail(str(exc))

    def summary(self) -> str:
        """Message counts so far, for logs and the ~/stop response."""
        counts = ", ".join(f"{name} {count}" for name, count in self.writer.counts.items())
        return f"{self.writer.message_count} messages ({counts or 'no topics yet'})"

    @quiet_on_shutdown
    def _log_progress(self) -> None:
        if self.writer.closed:
            return
        waiting = f"; waiting for {', '.join(self._pending)}" if self._pending else ""
        self.get_logger().info(f"recorded {self.summary()}{waiting}")

    # -- ending ---------------------------------------------------------------------------

    def finalise(self, log: bool = True) -> bool:
        """Stop recording and write the MCAP summary and ``metadata.yaml``; idempotent.

        Returns whether the bag was finalised now (False if it was already closed). With
        ``log=False`` it makes no ROS calls, for use after the node is destroyed.
        """
        if self.writer.closed:
            return False
        if log:
            for subscription in self._recorded_subs.values():
                self.destroy_subscription(subscription)
        self._recorded_subs.clear()
        self.writer.close()
        if log:
            self.get_logger().info(f"bag {self.writer.path} finalised: {self.summary()}")
        return True

    def _fail(self, message: str) -> None:
        self.get_logger().error(f"{message}; stopping")
        self.exit_code = 1
        try:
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
        response.success = finalised
        state = "finalised" if finalised else "already finalised"
        response.message = f"bag {self.writer.path} {state}: {self.summary()}"
        if self.get_parameter("exit_on_stop").value and not self.done.done():
            # Leave time for the response to reach the client before the process exits.
            timer = None

            def _exit():
                timer.cancel()
                if not self.done.done():
                    self.done.set_result(0)

            timer = self.create_timer(STOP_EXIT_DELAY, _exit, clock=self._steady)
        return response


def _spin(node: RecorderNode) -> int:
    """Take messages until ``node.done`` (stop service, error) or shutdown."""
    spin_until_shutdown(node, node.executor_name, node.done)
    return node.exit_code


def _teardown(node: RecorderNode, code: int) -> int:
    """Destroy the node, then finalise the bag (also after a signal) and log it."""
    # Destroy first: after a signal the context is shut down, and the node's logger would try
    # to publish to /rosout.
    logger_name = node.get_logger().name
    node.destroy_node()
    logger = rclpy.logging.get_logger(logger_name)
    try:
        if node.finalise(log=False):
            logger.info(f"bag {node.writer.path} finalised: {node.summary()}")
    except BagError as exc:
        logger.error(str(exc))
        code = 1
    return code or node.exit_code


def main(args=None) -> int:
    """Run the recorder until Ctrl-C, SIGTERM, ``~/stop`` or shutdown; return the exit code.

    The bag is finalised in the teardown, also after a signal; a bag error gives exit code 1.
    """
    return run_node(RecorderNode, NODE_NAME, (RecorderError, *PARAMETER_ERRORS), args, spin=_spin,
                    teardown=_teardown)


if __name__ == "__main__":
    raise SystemExit(main())
