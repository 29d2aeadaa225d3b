"""Bags recorded in turn from raw subscriptions, each cut and drained without loss (no rclpy).

The recorder node's logic, kept free of rclpy so that routing, loss counting and the drain are
unit-tested with scripted subscriptions: a subscription here is anything with
``handle.take_message(msg_type, raw)`` (returning ``(cdr bytes, message info)`` or None, the
info holding ``source_timestamp``, ``received_timestamp`` and ``publication_sequence_number``
as rclpy's raw take does), ``msg_type`` and ``get_publisher_count()``.

A :class:`Recording` owns one thread that takes every queued message of every subscription in
each pass and writes it to the bag it belongs to. Which bag is decided by the writer's source
timestamp (system time): a bag holds what was sent after it was opened (the first one: all)
and, once cut, up to the cut. ``next_bag`` cuts the bag being written and opens the next at
the same instant, so a sample is in exactly one of the two; ``stop`` cuts without a successor.
A cut bag is drained: it is finalised once each topic has delivered a sample its publisher
sent after the cut (reliable and in order, every earlier one has then arrived), or has no
publisher left, or has been quiet for ``quiet`` seconds, or after ``timeout``. With a
successor the first happens as soon as the next run's samples flow, so a bag change costs the
loop nothing; the quiet rule is for idle publishers and must exceed the middleware's repair
time (a sample the transport dropped is re-sent only after the writer's next heartbeat).
Between ``stop`` and the next bag the thread takes and discards, so reliable writers are
never held back by a recorder that is not recording.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import threading
import time
from typing import Callable

from emps_control.bag import BagError, BagWriter

# s: the take thread sleeps this long when all queues were empty. Polled, not a wait set: an
# rcl wait set over these subscriptions, waited on in this thread, crashed in rmw_fastrtps'
# __rmw_wait (SIGSEGV, gdb) once a remote publisher matched. 1 kHz of empty takes is ~1 % CPU.
TAKE_POLL = 0.001
GAPS_KEPT = 20      # per topic and bag: the first gaps are listed in the report, all are counted
WAIT_MARGIN = 1.0   # s a stop waits beyond the drain timeout for the take thread to finalise


class RecordingError(RuntimeError):
    """A bag cannot be opened now (another one is still draining); nothing was changed."""


def message_class(type_name: str):
    """Return the Python class of a ROS message type ``pkg/msg/Name`` (ImportError if none)."""
    pkg, sub, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)


def skipped(last: int | None, seq: int | None, publishers: int) -> int:
    """Return how many sequence numbers a writer skipped between ``last`` and ``seq``.

    Only with exactly one publisher (several interleave their numbers); a number going back is
    a restarted publisher, not a loss.
    """
    if seq is None or last is None or publishers != 1 or seq <= last:
        return 0
    return seq - last - 1


@dataclasses.dataclass
class TopicTally:
    """What one topic delivered into one bag: holes in its writer's sequence, the cut."""

    publishers: int = 1
    lost: int = 0
    gaps: list = dataclasses.field(default_factory=list)   # [first missing, count], first few
    after_stop: int = 0       # sent after the cut and written to no bag
    past_cut: bool = False    # a sample sent after the cut arrived: all earlier ones did
    last_arrival: float = 0.0  # monotonic s

    def lose(self, first: int, missing: int) -> None:
        """Count ``missing`` samples lost from sequence number ``first`` on."""
        self.lost += missing
        if len(self.gaps) < GAPS_KEPT:
            self.gaps.append([first, missing])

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


@dataclasses.dataclass
class Source:
    """A recorded topic: its subscription and what a bag needs to describe it."""

    subscription: object
    type_name: str
    offered_qos_profiles: list
    type_hash: str | None
    publishers: int


class Bag:
    """One bag of a recording: its writer, its time window and each topic's tally."""

    def __init__(self, writer: BagWriter, start_ns: int | None):
        self.writer = writer
        self.start_ns = start_ns          # system ns; None: everything received
        self.cut_ns: int | None = None    # system ns of the cut; None while recording
        self.tallies: dict[str, TopicTally] = {}
        self.successor = False    # cut by next_bag: the take thread finalises it when drained
        self.undrained: list[str] | None = None    # set when finalised
        self.drained = threading.Event()
        self._cut_mono = 0.0
        self._quiet = 0.0
        self._deadline = 0.0

    @property
    def path(self):
        """The bag directory."""
        return self.writer.path

    def add(self, topic: str, source: Source) -> None:
        """Describe ``topic`` in the bag (before its first message)."""
        self.writer.add_topic(topic, source.type_name,
                              offered_qos_profiles=source.offered_qos_profiles,
                              type_hash=source.type_hash)
        self.tallies[topic] = TopicTally(publishers=source.publishers)

    def holds(self, source_ns: int) -> bool:
        """Whether a sample sent at ``source_ns`` belongs to this bag."""
        return ((self.start_ns is None or source_ns > self.start_ns)
                and (self.cut_ns is None or source_ns <= self.cut_ns))

    def cut(self, cut_ns: int, quiet: float, timeout: float) -> None:
        """End the bag at ``cut_ns``; drain for at most ``timeout`` s (see the module doc)."""
        now = time.monotonic()
        if self.cut_ns is None:
            self.cut_ns, self._cut_mono, self._quiet = cut_ns, now, quiet
            self._deadline = now + timeout
        else:     # cut already: only shorten the drain (a signal during a stop)
            self._quiet = min(self._quiet, quiet)
            self._deadline = min(self._deadline, now + timeout)

    def pending(self, sources: dict[str, Source]) -> list[str]:
        """Topics not known to have delivered everything sent before the cut (all before it)."""
        if self.cut_ns is None:
            return list(self.tallies)
        now = time.monotonic()
        return [topic for topic, tally in self.tallies.items()
                if not (tally.past_cut or _publishers_gone(sources.get(topic))
                        or now - max(tally.last_arrival, self._cut_mono) >= self._quiet)]

    def due(self, sources: dict[str, Source]) -> bool:
        """Whether a cut bag is drained or out of time."""
        return self.cut_ns is not None and (time.monotonic() > self._deadline
                                            or not self.pending(sources))

    def complete(self) -> bool:
        """Whether nothing was lost and (once finalised) every topic drained."""
        return not any(t.lost for t in self.tallies.values()) and not self.undrained

    def report(self, sources: dict[str, Source]) -> dict:
        """Per-topic messages, lost samples (with the first gaps) and drain state."""
        counts = self.writer.counts
        undrained = set(self.pending(sources) if self.undrained is None else self.undrained)
        return {topic: tally.report(counts.get(topic, 0), topic not in undrained)
                for topic, tally in self.tallies.items()}

    def summary(self) -> str:
        """Message counts and what was lost or not drained, for logs and service answers."""
        counts = ", ".join(f"{name} {count}" for name, count in self.writer.counts.items())
        text = f"{self.writer.message_count} messages ({counts or 'no topics yet'})"
        lost = ", ".join(f"{name} {t.lost}" for name, t in self.tallies.items() if t.lost)
        if lost:
            text += f"; LOST samples: {lost}"
        if self.undrained:
            text += f"; not drained: {', '.join(self.undrained)}"
        return text

    def finalise(self, sources: dict[str, Source]) -> None:
        """Write the report into ``metadata.yaml`` and close the writer (raises BagError)."""
        self.undrained = self.pending(sources)
        self.writer.custom_data.update({
            "emps_recorder.complete": "true" if self.complete() else "false",
            "emps_recorder.topics": json.dumps(self.report(sources), sort_keys=True),
        })
        self.writer.close()


def _publishers_gone(source: Source | None) -> bool:
    """Whether no publisher is matched any more: nothing else can arrive on the topic."""
    try:
        return source is not None and source.subscription.get_publisher_count() == 0
    except Exception:   # the context was shut down (a signal): not known
        return False


class Recording:
    """The take thread and the bags in turn: one being written, at most one more draining.

    ``clock`` gives the log time (``ros_time_is_active``, ``now().nanoseconds``; else the
    receive time is used); ``on_gap(topic, missing, seq, bag)`` is called from the thread at
    each loss, ``on_finalised(bag)`` when it finalised a superseded bag, ``on_error(text)``
    when it cannot write (the thread then ends).
    """

    def __init__(self, writer: BagWriter, clock, flush_period: float,
                 on_error: Callable, on_gap: Callable, on_finalised: Callable):
        self._clock = clock
        self._flush_period = flush_period
        self._on_error, self._on_gap, self._on_finalised = on_error, on_gap, on_finalised
        self.lock = threading.Lock()
        self.sources: dict[str, Source] = {}
        self._last_seq: dict[str, int] = {}
        self.bag: Bag | None = Bag(writer, None)      # the bag being written
        self.closing: Bag | None = None               # cut by next_bag, still draining
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder_take", daemon=True)
        self._thread.start()

    # -- called from the node ---------------------------------------------------------------

    def add(self, topic: str, source: Source) -> None:
        """Record ``topic`` from now on, in this bag and the next ones (raises BagError)."""
        with self.lock:
            if self.bag is not None:
                self.bag.add(topic, source)
            self.sources[topic] = source

    def next_bag(self, open_writer: Callable[[], BagWriter], quiet: float,
                 timeout: float) -> tuple[Bag, Bag | None]:
        """Cut the bag being written and write a new one (``open_writer()``) from then on.

        Returns the new bag and the one cut (finalised by the thread once drained; None if
        none was being written). Raises RecordingError while an earlier bag is still draining
        and BagError if the new one cannot be made; either way nothing changed.
        """
        with self.lock:
            if self.closing is not None:
                raise RecordingError(f"bag {self.closing.path} is still draining; try again "
                                     "once it is finalised")
            writer = open_writer()
            cut_ns = time.time_ns()
            new = Bag(writer, cut_ns)
            try:
                for topic, source in self.sources.items():
                    new.add(topic, source)
            except BagError:
                writer.close()
                raise
            old, self.bag = self.bag, new
            if old is not None:
                old.successor = True
                old.cut(cut_ns, quiet, timeout)
                self.closing = old
        return new, old

    def stop(self, quiet: float, timeout: float) -> Bag | None:
        """Cut the bag being written, drain it and finalise it; return it (None: no bag).

        Waits for a bag cut by ``next_bag`` too. Raises BagError if it cannot be finalised.
        """
        with self.lock:
            bag, closing = self.bag, self.closing
            if bag is not None:
                bag.cut(time.time_ns(), quiet, timeout)
        if closing is not None:
            closing.drained.wait(timeout + WAIT_MARGIN)
        if bag is None:
            return None
        if self._thread.is_alive():
            bag.drained.wait(timeout + WAIT_MARGIN)
        with self.lock:
            if self.bag is bag:
                self.bag = None
                bag.finalise(self.sources)
        return bag

    def shutdown(self, quiet: float, timeout: float) -> list[Bag]:
        """Drain every open bag (bounded), stop the thread, finalise them; return them."""
        with self.lock:
            bags = [b for b in (self.closing, self.bag) if b is not None]
            for bag in bags:
                bag.successor = False       # finalised here, not by the thread
                bag.cut(time.time_ns(), quiet, timeout)
        if self._thread.is_alive():
            for bag in bags:
                bag.drained.wait(timeout + WAIT_MARGIN)
        self._halt.set()
        self._thread.join()
        finalised = []
        with self.lock:
            self.bag = self.closing = None
            for bag in bags:
                if not bag.writer.closed:
                    bag.finalise(self.sources)
                    finalised.append(bag)
        return finalised

    def destroy_subscriptions(self) -> None:
        """Destroy the subscriptions once the thread has stopped (after :meth:`shutdown`)."""
        with self.lock:
            sources, self.sources = list(self.sources.values()), {}
        for source in sources:
            source.subscription.destroy()

    # -- the take thread --------------------------------------------------------------------

    def _run(self) -> None:
        next_flush = time.monotonic() + self._flush_period
        try:
            while not self._halt.is_set():
                took = self._take_all()
                now = time.monotonic()
                if self._flush_period > 0 and now >= next_flush:
                    next_flush = now + self._flush_period
                    with self.lock:
                        if self.bag is not None:
                            self.bag.writer.flush()
                self._finish_drained()
                if not took:
                    self._halt.wait(TAKE_POLL)
        except BagError as exc:
            self._on_error(str(exc))
            with self.lock:
                for bag in (self.closing, self.bag):
                    if bag is not None:
                        bag.drained.set()

    def _finish_drained(self) -> None:
        """Finalise a superseded bag once drained; wake whoever waits for a stopped one."""
        with self.lock:
            bags = [b for b in (self.closing, self.bag) if b is not None and b.due(self.sources)]
            finalised = []
            for bag in bags:
                if bag.successor and bag is self.closing:
                    bag.finalise(self.sources)
                    self.closing = None
                    finalised.append(bag)
                bag.drained.set()
        for bag in finalised:
            self._on_finalised(bag)

    def _bags_of(self, topic: str) -> tuple[list[Bag], int]:
        """Return the open bags that record ``topic`` and the system time of the look-up.

        A bag opened later is cut later (both under the lock): a sample sent before that time
        cannot belong to it.
        """
        with self.lock:
            return ([b for b in (self.closing, self.bag) if b is not None and topic in b.tallies],
                    time.time_ns())

    def _take_all(self) -> bool:
        """Take every queued message and write it to its bag; return whether there was any."""
        took = False
        with self.lock:
            sources = list(self.sources.items())
        sim_time = self._clock.ros_time_is_active
        for topic, source in sources:
            bags, seen_ns = self._bags_of(topic)
            batches: dict[int, list] = {}
            while (taken := source.subscription.handle.take_message(
                    source.subscription.msg_type, True)) is not None:
                took = True
                data, info = taken
                sent = info["source_timestamp"]
                if sent > seen_ns:    # sent after the bags were looked up: one may be new
                    bags, seen_ns = self._bags_of(topic)
                target = next((b for b in bags if b.holds(sent)), None)
                for bag in bags:
                    if bag.cut_ns is not None and sent > bag.cut_ns:
                        tally = bag.tallies[topic]
                        tally.past_cut = True
                        tally.after_stop += target is None
                seq = info["publication_sequence_number"]
                missing = skipped(self._last_seq.get(topic), seq, source.publishers)
                self._last_seq[topic] = seq
                if target is None:
                    continue
                if missing:
                    target.tallies[topic].lose(seq - missing, missing)
                    self._on_gap(topic, missing, seq, target)
                log_ns = self._clock.now().nanoseconds if sim_time \
                    else info["received_timestamp"]
                batches.setdefault(id(target), [target, []])[1].append((data, log_ns))
            now = time.monotonic()
            for bag, batch in batches.values():
                bag.tallies[topic].last_arrival = now
                with self.lock:
                    if not bag.writer.closed:
                        for data, log_ns in batch:
                            bag.writer.write(topic, data, log_ns)
        return took

