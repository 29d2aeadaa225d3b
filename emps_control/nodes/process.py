"""How a node process runs and ends: executor, spin, signals, exit codes, fast exit."""

from __future__ import annotations

import atexit
import faulthandler
import functools
import gc
import os
import signal
import sys
import traceback

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.parameter import Parameter

from emps_control.nodes import STACK_DUMP_SIGNAL
from emps_control.nodes.parameters import PARAMETER_ERRORS

try:  # rclpy 7.1.6 (the pinned Jazzy wheels) has it; older Jazzy releases may not
    from rclpy.experimental import EventsExecutor
except ImportError:  # pragma: no cover
    EventsExecutor = None


def client_node(name: str, domain_id: int):
    """Return ``(context, node, executor)``: a tool's own node in a context of its own.

    No signal handlers: the tool (emps_demo, a stress run) handles Ctrl-C and stops its node
    processes itself; a single-threaded executor it spins when it waits.
    """
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    return context, node, executor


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


def freeze_start_up_heap() -> None:
    """Keep what start-up built (numpy, python-control, rclpy: ~130k objects) out of the GC.

    A full collection of a node's heap takes 30-40 ms (measured), so it stalled the realtime
    loop whenever it came: the plant's ticks 29-101 ms apart in the kill stress, late commands
    of the controller. Frozen objects are never traversed again; what the loop allocates
    afterwards is collected as before.
    """
    gc.collect()
    gc.freeze()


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
        freeze_start_up_heap()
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
