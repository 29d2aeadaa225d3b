"""``recorder`` node: record topics into a rosbag2 (MCAP) bag, as ``ros2 bag record -s mcap`` does.

There is no rosbag2 in the wheel-based install. This node discovers each topic's type and its
publishers' QoS from the graph, subscribes with ``raw=True`` (the CDR bytes are stored as they
come, nothing is deserialised) and writes them with :class:`emps_control.bag.BagWriter`: log time
is the receive time on the node's clock (sim time with ``use_sim_time``, 0 until the first clock
message), publish time the message's header stamp when it has one. The bag is finalised on
SIGINT, SIGTERM, external shutdown and the ``~/stop`` service; an unusable ``output_dir`` is an
error at start (exit code 1), not mid-run.

Nothing is lost silently (issue #12):

* Flow control. A topic whose publishers all offer reliable is subscribed reliable keep-all:
  the reader drops nothing it has not handed over. The loop's writers keep the last 1000
  samples, and in lockstep the plant waits every 500 samples until its readers have
  acknowledged all it sent (``ACK_PACE``), so a recorder that falls behind slows the loop down
  instead of a writer overwriting a sample it does not have yet. That is what lost samples
  before: a recorder 1000 samples behind (about 1 s of a loaded lockstep loop) lost the oldest
  on every topic at once.
* Off the executor. A thread of its own takes every queued message of all subscriptions in
  each pass (polled, see ``TAKE_POLL``) and writes them; the executor only serves ``~/stop``,
  discovery and the logs. The subscriptions are the node's but not registered with it
  (:class:`RawSubscription`), so the executor does not take their messages.
* Counted. Each message carries its writer's publication sequence number; a jump is a lost
  sample, counted per topic, warned about at once and reported in the progress log, the
  ``~/stop`` response and ``metadata.yaml`` (``custom_data``). With several publishers on one
  topic the numbers interleave, so the count is only made for topics with one publisher.
* Drained. ``~/stop`` and a signal first take what the subscriptions still hold and wait (up
  to ``drain_timeout``) until each topic delivered a sample its publisher sent after the stop
  (so, reliable and in order, every earlier one has arrived), or has no publisher left, or has
  been quiet for ``drain_quiet`` (an idle publisher). Samples sent after the stop are not
  written. ``drain_quiet`` must exceed the middleware's repair time: a sample the transport
  dropped (a starved reader's shared-memory queue) is re-sent only after the writer's next
  heartbeat (Fast DDS: every 3 s); a topic was seen silent for > 0.2 s while the loop ran.
  After SIGINT or SIGTERM the drain is bounded by ``SIGNAL_DRAIN`` (a node exits within a
  second of a signal), so only ``~/stop`` waits out the repair time. ``~/stop`` answers
  ``success: false`` if a sample was lost or a topic did not drain.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import threading
import time

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.task import Future
from rclpy.type_support import check_is_valid_msg_type
from std_srvs.srv import Trigger

from emps_control.bag import (
    BagError,
    BagWriter,
    default_bag_path,
    message_definition,
)
from emps_control.config import node_schema
from emps_control.nodes.parameters import PARAMETER_ERRORS, declare_parameters, node_defaults
from emps_control.nodes.process import (
    declare_executor_parameter,
    quiet_on_shutdown,
    run_node,
    spin_until_shutdown,
)
from emps_control.nodes.qos import SERVICE_QOS
from emps_plant_sim.checks import ParameterError

NODE_NAME = "recorder"
CONFIG = "recorder"
SCHEMA = node_schema(NODE_NAME)
DISCOVERY_PERIOD = 0.1
STOP_EXIT_DELAY = 0.5
# s: the take thread sleeps this long when all queues were empty. Polled, not a wait set: an
# rcl wait set over these subscriptions, waited on in this thread, crashed in rmw_fastrtps'
# __rmw_wait (SIGSEGV, gdb) once a remote publisher matched. 1 kHz of empty takes is ~1 % CPU.
TAKE_POLL = 0.001
SIGNAL_DRAIN = (0.2, 0.5)   # s: quiet and timeout of the drain after a signal (exit within 1 s)
GAPS_KEPT = 20      # per topic: the first gaps are listed in the report, all are counted


class RecorderError(RuntimeError):
    """The recorder cannot start or continue; the message is meant for the user."""


class RecorderParamError(ParameterError):
    """A recorder parameter breaks a rule of its schema."""

    owner = "recorder"


def _message_class(type_name: str):
    pkg, sub, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)


def subscription_qos(offers: list, depth: int) -> QoSProfile:
    """Return a QoS that connects to all offering publishers, as rosbag2 adapts it.

    Reliable / transient-local only if every publisher offers it (else best-effort / volatile,
    which match everybody). Reliable is keep-all: the reader never drops a sample it has not
    handed over, and a full one stops acknowledging, which the lockstep plant waits for
    (``ACK_PACE``). Best effort is keep-last ``depth``: nothing holds its writers back anyway.
    """
    reliable = all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


@dataclasses.dataclass
class TopicTally:
    """What one topic delivered: messages written, and holes in its writer's sequence numbers."""

    publishers: int = 1       # sequence numbers are checked only with exactly one
    lost: int = 0
    gaps: list = dataclasses.field(default_factory=list)   # [first missing, count], first few
    after_stop: int = 0       # sent after the stop: not written
    past_cut: bool = False    # a sample sent after the stop arrived: all earlier ones did
    last_seq: int | None = None
    last_arrival: float = 0.0  # monotonic s

    def count(self, seq: int | None) -> int:
        """Take note of sequence number ``seq``; return how many were skipped before it."""
        last, self.last_seq = self.last_seq, seq
        if seq is None or last is None or self.publishers != 1 or seq <= last:
            return 0      # first of a stream (also a restarted publisher): nothing to compare
        missing = seq - last - 1
        if missing:
            self.lost += missing
            if len(self.gaps) < GAPS_KEPT:
                self.gaps.append([last + 1, missing])
        return missing

    def report(self, messages: int, drained: bool) -> dict:
        """Return the per-topic entry of the recording report."""
        entry = {"messages": messages, "lost": self.lost, "drained": drained}
        if self.gaps:
            entry["gaps"] = [list(gap) for gap in self.gaps]
        if self.publishers != 1:
            entry["publishers"] = self.publishers
        if self.after_stop:
            entry["sent_after_stop"] = self.after_stop
        return entry


class RawSubscription:
    """A raw subscription of the recorder node that no executor sees: the take thread takes it.

    Made with rclpy's ``_rclpy.Subscription`` (what ``Node.create_subscription`` makes inside)
    and not registered with the node, so the EventsExecutor, which takes the messages of every
    subscription a node lists, leaves it alone; in the graph it is the node's, as with
    ``ros2 bag record``. The topic name resolves and remaps as for ``create_subscription``.
    """

    def __init__(self, node: Node, msg_type, topic: str, qos: QoSProfile):
        self.msg_type = msg_type
        check_is_valid_msg_type(msg_type)   # also loads the type support, as rclpy does
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic,
                                              qos.get_c_qos_profile())

    def get_publisher_count(self) -> int:
        """Return the number of matched publishers."""
        return self.handle.get_publisher_count()

    def destroy(self) -> None:
        """Destroy it (before its node)."""
        self.handle.destroy_when_not_in_use()


class TakeLoop:
    """The thread that takes every message of the recorded subscriptions and writes it.

    Each pass takes every queued message of every subscription and writes the batch under
    ``lock``; it sleeps ``TAKE_POLL`` only when all queues were empty. The
    subscriptions must belong to a node no executor spins, or it would take them too.
    """

    def __init__(self, writer: BagWriter, clock, flush_period: float, on_error, on_gap):
        self._writer = writer
        self._clock = clock
        self._flush_period = flush_period
        self._on_error = on_error
        self._on_gap = on_gap
        self.lock = threading.Lock()
        self.tallies: dict[str, TopicTally] = {}
        self._subscriptions: dict[str, object] = {}
        self._cut_ns: int | None = None     # system time of the stop; None while recording
        self._stop = threading.Event()    # set to end the sleep between polls early
        self._thread = threading.Thread(target=self._run, name="recorder_take", daemon=True)
        self._thread.start()

    def add(self, topic: str, subscription, publishers: int) -> None:
        """Start taking ``subscription``'s messages, written to bag topic ``topic``."""
        with self.lock:
            self.tallies[topic] = TopicTally(publishers=publishers)
            self._subscriptions[topic] = subscription

    def drain(self, quiet: float, timeout: float) -> list[str]:
        """Take until every topic is drained (see the module docstring); stop the thread.

        Returns the topics that were not drained within ``timeout``. Idempotent.
        """
        if self._cut_ns is None:
            self._cut_ns = time.time_ns()
            self._cut_mono = time.monotonic()
            self._quiet = quiet
            self._deadline = self._cut_mono + timeout
            self._stop.set()
        self._thread.join()
        return self.undrained()

    def destroy_subscriptions(self) -> None:
        """Destroy the subscriptions once the thread has stopped (after :meth:`drain`)."""
        with self.lock:
            subscriptions, self._subscriptions = list(self._subscriptions.values()), {}
        for subscription in subscriptions:
            subscription.destroy()

    def undrained(self) -> list[str]:
        """Return the topics not known to have delivered everything sent before the stop."""
        if self._cut_ns is None:
            return list(self.tallies)
        now = time.monotonic()
        return [topic for topic, tally in self.tallies.items()
                if not (tally.past_cut or self._publishers_gone(topic)
                        or now - max(tally.last_arrival, self._cut_mono) >= self._quiet)]

    def _publishers_gone(self, topic: str) -> bool:
        """Whether no publisher is matched any more: nothing else can arrive on ``topic``."""
        try:
            return self._subscriptions[topic].get_publisher_count() == 0
        except Exception:   # the context was shut down (a signal): not known
            return False

    def _run(self) -> None:
        next_flush = time.monotonic() + self._flush_period
        try:
            while True:
                took = self._take_all()
                now = time.monotonic()
                if self._flush_period > 0 and now >= next_flush:
                    next_flush = now + self._flush_period
                    with self.lock:
                        self._writer.flush()
                if self._cut_ns is not None and (not self.undrained() or now > self._deadline):
                    return
                if not took:
                    self._stop.wait(TAKE_POLL)
        except BagError as exc:
            self._on_error(str(exc))

    def _take_all(self) -> bool:
        """Take and write every queued message; return whether there was any."""
        took = False
        with self.lock:
            subscriptions = list(self._subscriptions.items())
        sim_time = self._clock.ros_time_is_active
        for topic, subscription in subscriptions:
            tally = self.tallies[topic]
            batch = []
            while True:
                taken = subscription.handle.take_message(subscription.msg_type, True)
                if taken is None:
                    break
                data, info = taken
                if self._cut_ns is not None and info["source_timestamp"] > self._cut_ns:
                    tally.past_cut = True
                    tally.after_stop += 1
                    continue
                log_ns = self._clock.now().nanoseconds if sim_time \
                    else info["received_timestamp"]
                batch.append((data, log_ns))
                missing = tally.count(info["publication_sequence_number"])
                if missing:
                    self._on_gap(topic, missing, tally)
            if batch:
                took = True
                tally.last_arrival = time.monotonic()
                with self.lock:
                    for data, log_ns in batch:
                        self._writer.write(topic, data, log_ns)
        return took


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
        self.drain_quiet = float(param("drain_quiet").value)
        self.drain_timeout = float(param("drain_timeout").value)
        output_dir = str(param("output_dir").value) or str(default_bag_path())
        self.done = Future()
        self.exit_code = 0
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._started = time.monotonic()
        self._warned_missing = False
        self._warned_types: set[str] = set()
        self._warned_gaps: set[str] = set()
        self._undrained: list[str] | None = None    # set by the drain at the stop
        try:
            self.writer = BagWriter(output_dir, chunk_size=int(param("chunk_size").value))
        except BagError as exc:
            raise RecorderError(str(exc)) from None
        self.take_loop = None
        try:
            self._start()
        except BaseException:   # whatever it is: leave a finalised (empty) bag
            self.writer.close()
            raise

    def _start(self) -> None:
        """Discover, take, log and serve ~/stop (apart, so that any failure closes the bag)."""
        # fully qualified, remapped name (what the graph and the bag show) -> requested name
        self._pending: dict[str, str] = {}
        for name in self.topics:
            self._pending.setdefault(self.resolve_topic_name(name), name)
        self.get_logger().info(
            f"recording to {self.writer.path}; waiting for publishers of "
            f"{', '.join(self._pending)}")
        self.take_loop = TakeLoop(self.writer, self.get_clock(),
                                  float(self.get_parameter("flush_period").value),
                                  self._on_take_error, self._on_gap)
        self._discovery_timer = self.create_timer(DISCOVERY_PERIOD, self._discover,
                                                  clock=self._steady)
        progress_period = float(self.get_parameter("progress_period").value)
        if progress_period > 0:
            self.create_timer(progress_period, self._log_progress, clock=self._steady)
        self.create_service(Trigger, "~/stop", self._on_stop, qos_profile=SERVICE_QOS)
        self._discover()

    def _declare_parameters(self) -> None:
        defaults = node_defaults(CONFIG, SCHEMA, RecorderError)
        declare_parameters(self, SCHEMA, defaults, RecorderParamError)

    # -- discovery ------------------------------------------------------------------------

    @quiet_on_shutdown
    def _discover(self) -> None:
        if self.writer.closed or self._undrained is not None:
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
            with self.take_loop.lock:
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
        # With the requested name: rcl expands and remaps it to `resolved` itself.
        subscription = RawSubscription(self, msg_class, requested, qos)
        self.take_loop.add(resolved, subscription, len(infos))
        del self._pending[resolved]
        self.get_logger().info(
            f"recording {resolved} [{type_name}] ({qos.reliability.name.lower()}, "
            f"{qos.history.name.lower()}, {qos.durability.name.lower()}, "
            f"{len(offers)} publisher(s))")

    # -- recording ------------------------------------------------------------------------

    def _on_gap(self, topic: str, missing: int, tally: TopicTally) -> None:
        """Warn at once (from the take thread) that a topic skipped sequence numbers."""
        first = topic not in self._warned_gaps
        self._warned_gaps.add(topic)
        self.get_logger().warning(
            f"{topic}: {missing} sample(s) lost before sequence number {tally.last_seq} "
            f"({tally.lost} lost on this topic so far)",
            throttle_duration_sec=0.0 if first else 1.0)

    def _on_take_error(self, message: str) -> None:
        """End the node with exit code 1: the take thread cannot write the bag."""
        self.get_logger().error(f"{message}; stopping")
        self.exit_code = 1
        if not self.done.done():
            self.done.set_result(1)

    def complete(self) -> bool:
        """Whether nothing was lost and (after the stop) every topic drained."""
        tallies = self.take_loop.tallies.values() if self.take_loop is not None else ()
        return not any(t.lost for t in tallies) and not self._undrained

    def report(self) -> dict:
        """Per-topic messages, lost samples (with the first gaps) and drain state."""
        counts = self.writer.counts
        undrained = set(self.take_loop.undrained() if self._undrained is None
                        else self._undrained)
        return {topic: tally.report(counts.get(topic, 0), topic not in undrained)
                for topic, tally in self.take_loop.tallies.items()}

    def summary(self) -> str:
        """Message counts so far and what was lost or not drained, for logs and ~/stop."""
        counts = ", ".join(f"{name} {count}" for name, count in self.writer.counts.items())
        text = f"{self.writer.message_count} messages ({counts or 'no topics yet'})"
        tallies = self.take_loop.tallies.items() if self.take_loop is not None else ()
        lost = ", ".join(f"{name} {t.lost}" for name, t in tallies if t.lost)
        if lost:
            text += f"; LOST samples: {lost}"
        if self._undrained:
            text += f"; not drained within {self.drain_timeout:g} s: {', '.join(self._undrained)}"
        return text

    @quiet_on_shutdown
    def _log_progress(self) -> None:
        if self.writer.closed:
            return
        waiting = f"; waiting for {', '.join(self._pending)}" if self._pending else ""
        self.get_logger().info(f"recorded {self.summary()}{waiting}")

    # -- ending ---------------------------------------------------------------------------

    def drain(self, quick: bool = False) -> None:
        """Take what is still on its way (see the module docstring), then stop taking.

        ``quick`` (after a signal) bounds quiet and timeout by ``SIGNAL_DRAIN``: a node exits
        within a second of SIGINT or SIGTERM; ``~/stop`` is the way to drain fully.
        """
        if self.take_loop is not None and self._undrained is None:
            quiet, timeout = self.drain_quiet, self.drain_timeout
            if quick:
                quiet, timeout = min(quiet, SIGNAL_DRAIN[0]), min(timeout, SIGNAL_DRAIN[1])
            self._undrained = self.take_loop.drain(quiet, timeout)

    def finalise(self, log: bool = True) -> bool:
        """Drain, stop recording and write the MCAP summary and ``metadata.yaml``; idempotent.

        Returns whether the bag was finalised now (False if it was already closed). With
        ``log=False`` it makes no ROS calls, for use after the node is destroyed.
        """
        if self.writer.closed:
            return False
        self.drain()
        if self.take_loop is not None:
            self.writer.custom_data.update({
                "emps_recorder.complete": "true" if self.complete() else "false",
                "emps_recorder.topics": json.dumps(self.report(), sort_keys=True),
            })
        if log and self.take_loop is not None:
            self.take_loop.destroy_subscriptions()
        self.writer.close()
        if log:
            log_level = self.get_logger().info if self.complete() else self.get_logger().error
            log_level(f"bag {self.writer.path} finalised: {self.summary()}")
        return True

    def destroy_node(self) -> None:
        """Destroy the recording subscriptions (after the drain) before the node."""
        if self.take_loop is not None:
            self.drain(quick=True)
            self.take_loop.destroy_subscriptions()
        super().destroy_node()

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
        response.success = finalised and self.complete()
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
    """Drain (taking still works after a signal), destroy the node, finalise the bag, log it."""
    # Destroy before logging: after a signal the context is shut down, and the node's logger
    # would try to publish to /rosout.
    logger_name = node.get_logger().name
    node.drain(quick=True)
    node.destroy_node()
    logger = rclpy.logging.get_logger(logger_name)
    try:
        if node.finalise(log=False):
            log_level = logger.info if node.complete() else logger.error
            log_level(f"bag {node.writer.path} finalised: {node.summary()}")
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
