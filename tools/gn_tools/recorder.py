"""Record topics to a rosbag2 bag (MCAP storage, version 9) without rosbag2: ``scripts/record``.

An rclpy node subscribes with ``raw=True`` (the serialized bytes are written unchanged) to every
topic of the contract (:data:`gn_tools.contract.TOPICS`), plus ``--topic`` names and, with
``--all``, every other topic it discovers. The contract's topics are subscribed at once with the
QoS their publishers offer by the contract (transient local for the latched ones, so their last
message is recorded even if it was published before the recorder started); other topics are
subscribed when discovered, with QoS adapted to their publishers (reliable / transient local only
if every publisher offers it, like ``ros2 bag record``). If a publisher offers a QoS that the
subscription cannot match, the subscription is made again with the adapted QoS.

Each topic's connection is added to the bag at its first message, with the type's definition
(rosbags type store: Jazzy + gn_interfaces from their .msg files), the publishers' RIHS01 type
hash and their ``offered_qos_profiles``. Timestamps are receive times in ns (rmw's
``received_timestamp``, system clock), like rosbag2's default. SIGINT/SIGTERM stop it cleanly:
messages already received are drained, then the bag is closed (MCAP summary + metadata.yaml).
Every ``flush_period`` (1 s) the messages received so far are written out as a complete MCAP chunk
and synced to disk, so a SIGKILL loses at most that much: the analysis reads such an unclosed bag
up to its last chunk (:func:`gn_tools.bagtypes.read_unclosed_mcap`), with a warning. Progress
(messages per topic) is printed every few seconds.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import StoragePlugin, Writer

from gn_ros.cdr import state_global_step
from gn_tools.bagtypes import build_typestore, ensure_type, qos_from_profile
from gn_tools.contract import STATE_TOPIC, TOPICS
from gn_tools.paths import RUNS, timestamped
from gn_tools.rosnode import NodeSession, rclpy_args, split_ros_args

DEFAULT_EXCLUDE = r"^/(rosout|parameter_events)$"


@dataclass(frozen=True)
class RecorderConfig:
    """What :class:`BagRecorder` records and how."""

    output: Path
    """Bag directory to create (must not exist)."""
    topics: tuple[str, ...] = tuple(TOPICS)
    """Topics to record (relative names resolve in the recorder's namespace)."""
    all_topics: bool = False
    """Also record every other topic discovered (except ``exclude``)."""
    exclude: str = DEFAULT_EXCLUDE
    """Regular expression of fully qualified topic names ``all_topics`` skips."""
    depth: int = 1000
    """History depth of each subscription (what may queue before the callback takes it)."""
    progress_period: float = 5.0
    """Seconds between progress lines (0: none)."""
    discovery_period: float = 0.5
    """Seconds between looks at the ROS graph for new topics and publishers."""
    flush_period: float = 1.0
    """Seconds between writes of the received messages to disk (what a SIGKILL can lose at most)."""
    ready_file: Path | None = None
    """Written once the subscriptions exist (for scripts that must wait for the recorder)."""
    state_file: Path | None = None
    """Written at the first message on ``gn_sim/state`` (run_stack starts the controller after it)."""
    reached_step: int | None = None
    """With ``reached_file``: the ``global_step`` whose state, once written to the bag, is announced."""
    reached_file: Path | None = None
    """Written once a ``gn_sim/state`` of ``global_step >= reached_step`` is in the bag (run_stack stops
    the simulator only after it: a state still in flight when its writer goes is lost)."""


@dataclass
class _Topic:
    name: str
    msg_type: str
    subscription: Any
    reliable: bool
    transient_local: bool
    connection: Any = None
    count: int = 0
    last_count: int = 0
    skipped: bool = False


def _message_class(msg_type: str) -> type:
    package, kind, name = msg_type.split("/")
    module = importlib.import_module(f"{package}.{kind}")
    return getattr(module, name)


class BagRecorder(Node):
    """The recorder node; call :meth:`close` to finish the bag."""

    def __init__(self, config: RecorderConfig, namespace: str = "", log: Callable[[str], None] | None = None) -> None:
        super().__init__("gn_recorder", namespace=namespace, start_parameter_services=False)
        self.config = config
        self.log = log or (lambda text: print(f"[record] {text}", flush=True))
        self.typestore = build_typestore()
        self.exclude = re.compile(config.exclude) if config.exclude else None
        self.wanted = {self.resolve_topic_name(t): t for t in config.topics}
        self.state_topic = self.resolve_topic_name(STATE_TOPIC)
        self.topics: dict[str, _Topic] = {}
        self.bytes = 0
        self.started = time.monotonic()
        self.writer = Writer(config.output, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.closed = False
        self.reached = False
        for full, relative in self.wanted.items():
            info = TOPICS.get(relative)
            if info is not None:
                self._subscribe(full, info.msg_type, info.reliable, info.transient_local)
        self.create_timer(config.discovery_period, self.discover)
        if config.flush_period > 0:
            self.create_timer(config.flush_period, self.flush)
        if config.progress_period > 0:
            self.create_timer(config.progress_period, self.progress)
        self.discover()
        if config.ready_file is not None:
            Path(config.ready_file).write_text(str(config.output) + "\n")
        self.log(
            f"recording {len(self.topics)} topic(s) to {config.output}"
            + (" (+ all discovered)" if config.all_topics else "")
        )

    def flush(self) -> None:
        """Write the messages received so far as a complete chunk and sync it to disk.

        rosbags' MCAP writer keeps up to 1 MiB in memory before it writes a chunk; closing the chunk
        early (its own ``close_chunk``, rosbags pinned in requirements) bounds the loss to one period.
        """
        if self.closed:
            return
        storage = self.writer.storage
        if storage is None or not storage.chunk.bio.tell():
            return
        storage.close_chunk()
        storage.bio.flush()
        os.fsync(storage.bio.fileno())

    # --- subscriptions -------------------------------------------------------------------
    def _subscribe(self, name: str, msg_type: str, reliable: bool, transient_local: bool) -> None:
        try:
            msg_class = _message_class(msg_type)
        except (ImportError, AttributeError, ValueError) as error:
            self.log(f"WARNING: cannot subscribe to {name}: type {msg_type} not importable ({error})")
            self.topics[name] = _Topic(name, msg_type, None, reliable, transient_local, skipped=True)
            return
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.config.depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE,
        )
        old = self.topics.get(name)
        if old is not None and old.subscription is not None:
            self.destroy_subscription(old.subscription)
        subscription = self.create_subscription(msg_class, name, self._callback(name), qos, raw=True)
        topic = _Topic(name, msg_type, subscription, reliable, transient_local)
        if old is not None:
            topic.connection, topic.count, topic.last_count = old.connection, old.count, old.last_count
        self.topics[name] = topic

    def _offered(self, name: str, msg_type: str) -> list[Any]:
        return [p for p in self.get_publishers_info_by_topic(name) if p.topic_type == msg_type]

    def discover(self) -> None:
        """Subscribe to new topics; re-subscribe where a publisher's QoS does not match ours."""
        for name, types in self.get_topic_names_and_types():
            wanted = name in self.wanted
            if not wanted and not (self.config.all_topics and not (self.exclude and self.exclude.search(name))):
                continue
            topic = self.topics.get(name)
            if topic is not None and topic.skipped:
                continue
            msg_type = topic.msg_type if topic is not None else types[0]
            if topic is None and len(types) > 1:
                self.log(f"WARNING: {name} has several types ({', '.join(types)}); recording {msg_type}")
            publishers = self._offered(name, msg_type)
            if not publishers:
                continue
            all_reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers)
            all_latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers)
            if topic is None:
                self._subscribe(name, msg_type, all_reliable, all_latched)
                if not self.topics[name].skipped:
                    self.log(f"subscribed to discovered topic {name} [{msg_type}]")
            elif (topic.reliable and not all_reliable) or (topic.transient_local and not all_latched):
                self.log(
                    f"WARNING: a publisher of {name} offers QoS that does not match the contract's "
                    f"(reliable={all_reliable}, transient_local={all_latched}); re-subscribing with that QoS"
                )
                self._subscribe(name, msg_type, all_reliable, all_latched)

    # --- writing -------------------------------------------------------------------------
    def _connection(self, topic: _Topic) -> Any:
        if not ensure_type(self.typestore, topic.msg_type):
            self.log(f"WARNING: no definition of {topic.msg_type} found; not recording {topic.name}")
            topic.skipped = True
            return None
        publishers = self._offered(topic.name, topic.msg_type)
        digest = self.typestore.hash_rihs01(topic.msg_type)
        hashes = {str(p.topic_type_hash) for p in publishers} - {"", "RIHS00_" + "0" * 64}
        if hashes and digest not in hashes:  # keep the definition's own hash: readers check the pair
            self.log(f"WARNING: {topic.name}: publisher type hash {sorted(hashes)} differs from the .msg's {digest}")
        msgdef, _ = self.typestore.generate_msgdef(topic.msg_type, ros_version=2)
        return self.writer.add_connection(
            topic.name,
            topic.msg_type,
            msgdef=msgdef,
            rihs01=digest,
            offered_qos_profiles=[qos_from_profile(p.qos_profile) for p in publishers],
        )

    def _callback(self, name: str) -> Callable[[bytes, dict], None]:
        def on_message(data: bytes, info: dict) -> None:
            topic = self.topics.get(name)
            if self.closed or topic is None or topic.skipped:
                return
            if topic.connection is None:
                topic.connection = self._connection(topic)
                if topic.connection is None:
                    return
            stamp = info.get("received_timestamp") if isinstance(info, dict) else None
            self.writer.write(topic.connection, int(stamp or time.time_ns()), data)
            if name == self.state_topic:
                self._on_state(topic, data)
            topic.count += 1
            self.bytes += len(data)

        return on_message

    def _on_state(self, topic: _Topic, data: bytes) -> None:
        if topic.count == 0 and self.config.state_file is not None:
            Path(self.config.state_file).write_text("state\n")
        if self.config.reached_file is None or self.config.reached_step is None or self.reached:
            return
        try:
            global_step = state_global_step(data)
        except ValueError:
            return  # recorded as it came; only the announcement needs the step
        if global_step >= self.config.reached_step:
            self.reached = True
            Path(self.config.reached_file).write_text(f"{global_step}\n")

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(t.count for t in self.topics.values())

    def progress(self) -> None:
        """One line: elapsed time, messages per topic (new since the last line), megabytes."""
        parts = []
        for topic in sorted(self.topics.values(), key=lambda t: t.name):
            if topic.skipped:
                continue
            parts.append(f"{topic.name} {topic.count} (+{topic.count - topic.last_count})")
            topic.last_count = topic.count
        elapsed = time.monotonic() - self.started
        self.log(f"{elapsed:.0f} s, {self.message_count} msgs, {self.bytes / 1e6:.1f} MB: " + ", ".join(parts))

    def close(self) -> None:
        """Stop taking messages and finish the bag (idempotent)."""
        if self.closed:
            return
        self.closed = True
        for topic in self.topics.values():
            if topic.subscription is not None:
                self.destroy_subscription(topic.subscription)
        self.writer.close()
        counts = ", ".join(f"{t.name} {t.count}" for t in sorted(self.topics.values(), key=lambda t: t.name) if t.count)
        self.log(f"bag closed: {self.config.output} ({self.message_count} messages: {counts or 'none'})")


def record(config: RecorderConfig, namespace: str = "", args: list[str] | None = None) -> int:
    """Run a recorder until SIGINT/SIGTERM, then drain and close the bag. Returns messages written."""
    with NodeSession(args) as session:
        recorder = session.add(BagRecorder(config, namespace=namespace))
        try:
            session.spin_until()
            # Drain what DDS already delivered: spin until nothing new arrives for 0.3 s (at most 3 s).
            deadline, quiet_since, seen = time.monotonic() + 3.0, time.monotonic(), recorder.message_count
            while time.monotonic() < deadline and time.monotonic() - quiet_since < 0.3:
                session.spin_once(timeout=0.05)
                if recorder.message_count != seen:
                    seen, quiet_since = recorder.message_count, time.monotonic()
            recorder.progress()
            return recorder.message_count
        finally:
            recorder.close()  # the bag is finished before the node goes


def main(argv: list[str] | None = None) -> int:
    argv, ros_args = split_ros_args(argv)
    parser = argparse.ArgumentParser(
        prog="scripts/record",
        description="Record the stack's topics to a rosbag2 bag (MCAP) until Ctrl-C or SIGTERM.",
        epilog="examples:\n  scripts/record -o runs/my_bag\n  scripts/record --all --exclude '^/tf'",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("-o", "--output", type=Path, help="bag directory to create (default runs/bag_<time>)")
    parser.add_argument("--topic", action="append", default=[], help="record this topic too (repeatable)")
    parser.add_argument("--only", action="store_true", help="record only the --topic topics, not the contract's")
    parser.add_argument("-a", "--all", action="store_true", help="also record every other discovered topic")
    parser.add_argument("--exclude", default=DEFAULT_EXCLUDE, help=f"regex of topics --all skips ({DEFAULT_EXCLUDE})")
    parser.add_argument("--namespace", default="", help="namespace the stack runs in (relative names resolve in it)")
    parser.add_argument("--progress-period", type=float, default=5.0, help="seconds between progress lines")
    parser.add_argument("--ready-file", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--state-file", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--reached-step", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--reached-file", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    output = args.output or timestamped(RUNS, "bag_")
    if output.exists():
        print(f"[record] ERROR: {output} exists; choose another --output or delete it", file=sys.stderr)
        return 2
    output.parent.mkdir(parents=True, exist_ok=True)
    topics = tuple(args.topic) if args.only else (*TOPICS, *[t for t in args.topic if t not in TOPICS])
    if not topics and not args.all:
        parser.error("nothing to record: --only needs at least one --topic (or use --all)")
    config = RecorderConfig(
        output=output,
        topics=topics,
        all_topics=args.all,
        exclude=args.exclude,
        progress_period=args.progress_period,
        ready_file=args.ready_file,
        state_file=args.state_file,
        reached_step=args.reached_step,
        reached_file=args.reached_file,
    )
    try:
        record(config, namespace=args.namespace, args=rclpy_args("gn_recorder", ros_args))
    except FileNotFoundError as error:
        print(f"[record] ERROR: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
