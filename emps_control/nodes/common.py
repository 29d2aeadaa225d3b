"""Helpers shared by the ROS nodes (plant_sim, reference_generator, controller, recorder).

One place for what the nodes must agree on: the QoS of the loop topics, the
plant's run id, how a parameter is declared and described, and how a node process
starts and ends (exit codes, fast exit from the command line).
"""

from __future__ import annotations

import atexit
import dataclasses
import faulthandler
import functools
import os
import signal
import sys
import traceback

import rclpy
import yaml
from diagnostic_msgs.msg import KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from emps_control.config import load_config
from emps_control.nodes import STACK_DUMP_SIGNAL

try:  # rclpy 7.1.6 (the pinned Jazzy wheels) has it; older Jazzy releases may not
    from rclpy.experimental import EventsExecutor
except ImportError:  # pragma: no cover
    EventsExecutor = None

PARAMETER_ERRORS = (InvalidParameterTypeException, InvalidParameterValueException)


class NodeStartError(RuntimeError):
    """The node cannot start with these parameters; the message is meant for the user."""


def reliable_qos(depth: int, transient_local: bool = False) -> QoSProfile:
    """Reliable keep-last QoS: the loop must lose nothing; latched for state topics."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient_local
                                  else DurabilityPolicy.VOLATILE))


# The QoS both ends of a topic must agree on, so it is defined once.
# measurement, reference, command: reliable. The writers keep 1000 samples so that an observer
# of the loop (the recorder, a test, rqt) lagging by up to 1 s of a 1 kHz run loses nothing (a
# reliable keep-last writer drops its oldest sample, acknowledged or not, when its history is
# full); in lockstep the plant also waits for its readers every ACK_PACE samples, so a slower
# observer slows the loop instead (issue #12). Not keep-all: a keep-all writer with a reader
# that was SIGKILLed (matched until its lease ends, ~20 s) blocks in publish for 100 ms and then
# fails, once its ~5000 samples are full (measured: after 6 s at 1 kHz). The loop's own readers
# keep 10: a controller that fell behind drops stale samples instead of working through a
# second of queued ones (depth is no part of QoS matching).
LOOP_QOS = reliable_qos(1000)
LOOP_READ_QOS = reliable_qos(10)
ACK_PACE = 500   # lockstep: samples between waits for the readers' acknowledgements (< 1000)
STATE_QOS = reliable_qos(1, transient_local=True)    # latched state (plant_state, profile_state)
# The nodes' services: rclpy's default service QoS keeps 10 requests (and responses), so the
# 11th of a burst of concurrent calls was dropped without an answer. 1000 answers any burst a
# user can plausibly send (tested with 300 in flight); each request is still served in turn.
SERVICE_QOS = reliable_qos(1000)


def quiet_on_shutdown(callback):
    """Wrap a node's callback so that shutting down while it runs is not an error.

    An error raised because a signal shut the context down during the callback (e.g.
    "publisher's context is invalid") is the requested shutdown; the EventsExecutor would log
    it as a fatal callback error. Any other error propagates.
    """
    @functools.wraps(callback)
    def wrapper(self, *args):
        try:
            return callback(self, *args)
        except Exception:
            if self.context.ok():
                raise
            return None
    return wrapper


def listened(publisher) -> bool:
    """Whether a volatile per-sample topic has a subscriber.

    If not, building and sending the message is skipped (nobody could ever receive it), which
    keeps unobserved diagnostics off the loop's CPU budget.
    """
    return publisher.get_subscription_count() > 0


def kv(key: str, value) -> KeyValue:
    """Return a DiagnosticStatus KeyValue: bools as true/false, floats as ``repr`` (exact)."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = repr(value)
    else:
        text = str(value)
    return KeyValue(key=key, value=text)


def plant_run(msg) -> str:
    """Return the ``run`` of a ``plant_state`` message ("" if none): new at each start, reset."""
    for status in msg.status[:1]:
        for value in status.values:
            if value.key == "run":
                return value.value
    return ""


@dataclasses.dataclass(frozen=True)
class Spec:
    """How one parameter is declared: meaning with unit, range, whether it needs a restart."""

    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = True
    constraints: str = ""


def node_defaults(config: str, node_name: str, specs: dict, error: type[Exception]) -> dict:
    """Return the defaults of ``node_name`` from ``config/<config>.yaml``; ``error`` if unusable.

    The parameter files are the defaults' one source of truth: a missing or broken file, or a
    stale one (an older install) that lacks a parameter the node declares, is a clear error at
    start, not a traceback or a node with parameters missing.
    """
    try:
        defaults = load_config(config, node_name)
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise error(f"cannot read config/{config}.yaml: {exc}") from None
    missing = sorted(set(specs) - set(defaults))
    if missing:
        raise error(f"config/{config}.yaml has no {', '.join(missing)} for node {node_name}")
    return defaults


def _as_double(parameter: Parameter) -> Parameter:
    """Retype an integer value of a floating-point parameter as that double (1 -> 1.0)."""
    if parameter.type_ is Parameter.Type.INTEGER:
        return Parameter(parameter.name, Parameter.Type.DOUBLE, float(parameter.value))
    return parameter


def declare_parameters(node, defaults: dict, specs: dict, fallback: Spec) -> None:
    """Declare each ``name: default`` with the descriptor of its spec (``fallback`` if none).

    The range follows the default's type (integer or floating point; none for bools); an
    integer default of a floating-point range is declared as a float, so that a YAML ``1``
    does not make the parameter an integer. An integer given for a floating-point parameter,
    as people type it (``-p x:=1``, ``x: 1`` in a ``--params-file``, ``ros2 param set N x 1``),
    is taken as that double, then range-checked like any other value.
    """
    # One pre-set callback per node: rclpy hands each registered one the original list and
    # concatenates their results, so a second callback would add the unconverted value again.
    doubles = getattr(node, "_emps_double_parameters", None)
    first_call = doubles is None
    if first_call:
        doubles = node._emps_double_parameters = set()
    # rclpy keeps the command line's and the files' values in _parameter_overrides and has no
    # public way to retype one before declare_parameter rejects it as the wrong type.
    overrides = getattr(node, "_parameter_overrides", {})
    for name, default in defaults.items():
        spec = specs.get(name, fallback)
        if isinstance(spec.low, float) and isinstance(default, int) \
                and not isinstance(default, bool):
            default = float(default)
        if isinstance(default, float):
            doubles.add(name)
            if name in overrides:
                overrides[name] = _as_double(overrides[name])
        descriptor = ParameterDescriptor(description=spec.description,
                                         read_only=spec.read_only,
                                         additional_constraints=spec.constraints)
        if spec.low is not None and not isinstance(default, bool):
            if isinstance(default, int):
                descriptor.integer_range = [IntegerRange(from_value=int(spec.low),
                                                         to_value=int(spec.high), step=0)]
            elif isinstance(default, float):
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(spec.low), to_value=float(spec.high), step=0.0)]
        node.declare_parameter(name, default, descriptor)
    if first_call:
        node.add_pre_set_parameters_callback(
            lambda parameters: [_as_double(p) if p.name in doubles else p for p in parameters])


AUTOACTIVATE = Spec("Configure and activate at start, so that `ros2 run` and the launch file "
                    "give a working node; false: wait for `ros2 lifecycle set` (bool)")


class ManagedNode(LifecycleNode):
    """A node managed by the ROS 2 lifecycle, as ros2_control's controllers and nav2's nodes.

    A subclass declares its parameters in ``__init__`` (they can be read and set while it is
    unconfigured) and ends it with :meth:`autoactivate`; :meth:`configure` builds the rest
    (an error fails the transition, logged; at start it is a ``startup_error`` with the
    message of a ``configure_errors`` one, else raised as it is), :meth:`activate`
    and :meth:`deactivate` say what being active means, :meth:`cleanup` drops what configure
    built. Cleanup and shutdown destroy every publisher, subscription, service, client and
    timer created since configure began, so a configure after a cleanup starts afresh.
    """

    configure_errors: tuple = ()
    startup_error: type[Exception] = RuntimeError

    def __init__(self, node_name: str, **kwargs):
        super().__init__(node_name, **kwargs)
        self.configure_error: Exception | None = None
        self._baseline: dict | None = None

    def autoactivate(self) -> None:
        """Configure and activate now if the ``autoactivate`` parameter is true.

        A failed configure is then a start-up error: its exception is raised.
        """
        if not self.get_parameter("autoactivate").value:
            self.get_logger().info("unconfigured: waiting for `ros2 lifecycle set`")
            return
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            error = self.configure_error
            if isinstance(error, self.configure_errors):
                raise self.startup_error(str(error)) from None
            raise error or RuntimeError("configure failed")
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            raise RuntimeError("activate failed")

    def configure(self) -> None:
        """Build what the node needs to run (load, design, endpoints)."""

    def activate(self) -> None:
        """Start acting (stepping, commanding)."""

    def deactivate(self) -> None:
        """Stop acting: zero torque."""

    def cleanup(self) -> None:
        """Drop what :meth:`configure` built (the endpoints are destroyed afterwards)."""

    def destroy_node(self) -> None:
        """Destroy the node, then its lifecycle state machine.

        The state machine holds the node's handle: without this the node would stay in the
        graph until the process ends (rclpy 7.1 does not destroy it).
        """
        super().destroy_node()
        self._state_machine.destroy_when_not_in_use()

    def _entities(self) -> dict:
        return {"publisher": set(self.publishers), "subscription": set(self.subscriptions),
                "service": set(self.services), "client": set(self.clients),
                "timer": set(self.timers)}

    def _destroy_configured(self) -> None:
        if self._baseline is None:
            return
        for kind, entities in self._entities().items():
            destroy = getattr(self, f"destroy_{kind}")
            for entity in entities - self._baseline[kind]:
                destroy(entity)
        self._baseline = None

    def on_configure(self, state) -> TransitionCallbackReturn:
        """Run :meth:`configure`; on a ``configure_errors`` error undo it and fail."""
        self._baseline = self._entities()
        self.configure_error = None
        try:
            self.configure()
        except Exception as exc:  # logged and kept: rclpy would swallow it without a word
            self.configure_error = exc
            self._destroy_configured()
            self.get_logger().error(f"configure failed: {type(exc).__name__}: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info("configured")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        """Run :meth:`activate` (and activate lifecycle publishers, if any)."""
        self.activate()
        return super().on_activate(state)

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        """Run :meth:`deactivate`."""
        self.deactivate()
        self.get_logger().info("deactivated")
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        """Run :meth:`cleanup`, then destroy the endpoints configure created."""
        self.cleanup()
        self._destroy_configured()
        self.get_logger().info("cleaned up: unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        """Deactivate and clean up from whatever state the node is in."""
        if state.label == "active":
            self.deactivate()
        if state.label in ("active", "inactive"):
            self.cleanup()
            self._destroy_configured()
        return TransitionCallbackReturn.SUCCESS

EXECUTORS = ("events", "single_threaded")


def declare_executor_parameter(node) -> str:
    """Declare the read-only ``executor`` parameter and return its value.

    ``events`` (default) is rclpy's EventsExecutor: it dispatches from a C++ event queue
    instead of rebuilding a wait set over every entity of the node (its parameter services
    included) at each wake-up, which halves the CPU a loop message costs here (see the
    README's Performance section). ``single_threaded`` is ``rclpy.spin``'s executor, for an
    rclpy without ``rclpy.experimental.EventsExecutor``.
    """
    descriptor = ParameterDescriptor(
        description="rclpy executor that spins this node: events | single_threaded",
        read_only=True, additional_constraints=" | ".join(EXECUTORS))
    try:
        name = node.declare_parameter("executor", EXECUTORS[0], descriptor).value
    except PARAMETER_ERRORS as exc:
        raise ValueError(f"executor: {exc}") from None
    if name not in EXECUTORS:
        raise ValueError(f"executor = {name!r}: must be one of {', '.join(EXECUTORS)}")
    if name == "events" and EventsExecutor is None:
        node.get_logger().warning("this rclpy has no EventsExecutor: using single_threaded")
        name = "single_threaded"
    return name


def make_executor(name: str):
    """Return the executor called ``name`` (see :func:`declare_executor_parameter`)."""
    return EventsExecutor() if name == "events" else SingleThreadedExecutor()


_retired_executors = []   # see spin_until_shutdown


def spin_until_shutdown(node, executor_name: str, done=None) -> None:
    """Spin ``node`` on the executor ``executor_name`` until shutdown or ``done`` completes.

    ``spin_once`` with a timeout in a loop: in rclpy 7.1 ``EventsExecutor.spin()`` delivers no
    callbacks and ``spin_once()`` without a timeout never returns. ``done`` (a Future) wakes
    the executor when it completes; not ``spin_until_future_complete``, which adds a wake-up
    callback to the future on every pass and keeps it until the future completes
    (ros2/rclpy#1371: one per message taken).
    """
    executor = make_executor(executor_name)
    # Never destroyed: an EventsExecutor destroyed with callbacks still registered aborts the
    # process ("Destroying callback manager with callbacks remaining", seen once in a stress
    # run of stops, cause not found). A node process ends soon after its spin; an in-process
    # caller keeps one executor per run.
    _retired_executors.append(executor)
    try:
        executor.add_node(node)
        if done is not None:
            done.add_done_callback(lambda _: executor.wake())
        while node.context.ok() and not (done is not None and done.done()):
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.remove_node(node)
        executor.shutdown()


def _spin(node) -> int:
    try:
        name = declare_executor_parameter(node)
    except ValueError as exc:
        node.get_logger().error(f"cannot start: {exc}")
        return 1
    spin_until_shutdown(node, name)
    return 0


def _destroy(node, code: int) -> int:
    node.destroy_node()
    return code


_participant_keepers = []   # see _keep_participant


def _keep_participant(node) -> None:
    """Keep the process's DDS participant alive until the process ends (command line only).

    rmw_fastrtps deletes the participant with the process's last node, and Fast DDS 2.14 can
    deadlock there: ``DomainParticipant::set_listener`` in ``destroy_participant`` waits, holding
    the GIL, for a discovery callback that waits for a lock of its own (seen as a node that
    ignores SIGINT and SIGTERM when its peers shut down at the same moment, stacks taken with
    py-spy). A second, hidden node without services keeps the participant, so destroying the
    node still removes it and its endpoints from the graph; the participant goes with the
    process (``exit_now``), its peers drop it at the end of its lease.
    """
    _participant_keepers.append(rclpy.create_node(
        f"_{node.get_name()}_exit", namespace=node.get_namespace(), context=node.context,
        use_global_arguments=False, enable_rosout=False, start_parameter_services=False,
        parameter_overrides=[Parameter("start_type_description_service", value=False)]))


_rclpy_handles_sigint = False   # set once rclpy.init has installed its handler


def _on_sigint(signum, frame) -> None:
    """Handle SIGINT at the Python level in a command-line node.

    Once ``rclpy.init`` has run, its own handler shuts the context down, which ends start-up
    or the spin loop, and then calls this one, which does nothing: a KeyboardInterrupt would be
    raised wherever Python is at that moment, in a callback (which the EventsExecutor logs as a
    fatal error) or in the middle of the start-up's error handling. Before, it is Python's
    default, KeyboardInterrupt.
    """
    if not _rclpy_handles_sigint:
        raise KeyboardInterrupt


def run_node(node_class, node_name: str, startup_errors: tuple, args=None, *, spin=_spin,
             teardown=_destroy) -> int:
    """Run ``node_class()`` until Ctrl-C, SIGTERM or shutdown; return the exit code (Jazzy).

    ``startup_errors`` raised while starting are logged as ``cannot start: ...`` and give exit
    code 1. ``spin(node)`` returns the code of a normal end, ``teardown(node, code)`` destroys
    the node and returns the final code. An error raised after a signal has shut the context
    down inside a callback (e.g. "publisher's context is invalid") is the requested shutdown,
    not an error. A command-line run (``args`` None) ends through :func:`exit_now`, also after
    an unexpected error (its traceback logged, exit code 1); an in-process caller gets it.
    """
    global _rclpy_handles_sigint
    if args is None:
        signal.signal(signal.SIGINT, _on_sigint)
        # Where it was: every thread's Python stack to stderr (even with the GIL held) on a
        # fatal signal, and on request, which the launcher makes of a node that does not stop.
        faulthandler.enable(all_threads=True)
        faulthandler.register(STACK_DUMP_SIGNAL, all_threads=True)
    node = None
    code = 0
    try:
        rclpy.init(args=args)
        if args is None:
            _rclpy_handles_sigint = True
        node = node_class()
        if args is None:
            _keep_participant(node)
        code = spin(node)
    except startup_errors as exc:
        rclpy.logging.get_logger(node_name).error(f"cannot start: {exc}")
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():              # not the requested shutdown: a real error
            if args is not None:
                raise
            traceback.print_exc()
            code = 1
    finally:
        if node is not None:
            code = teardown(node, code)
        rclpy.try_shutdown()
    return code if args is not None else exit_now(code)


def exit_now(code: int) -> int:
    """End the process now that rclpy is shut down: run the atexit handlers, skip teardown.

    Tearing down numpy, scipy and python-control module by module takes 0.5-1 s, too long for
    "exit within a second of SIGINT/SIGTERM"; nothing in them needs finalising, and neither do
    rclpy's and Fast DDS's C++ objects, whose destructors would run while the middleware's
    threads still do (the node is destroyed and rclpy shut down before; a recorder's bag is
    finalised in its teardown). Only for the command line (``args`` None): an in-process caller
    of ``main(args)`` gets the code back.
    """
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
