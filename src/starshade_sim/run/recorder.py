"""Recorder node: subscribes raw (CDR bytes, no deserialisation cost) to every topic of the graph
and writes them to a rosbag2 bag with rosbags; feeds the run statistics from the same messages.
Closes the bag on 'run complete' (once every per-tick topic has all its ticks), SIGINT or SIGTERM.

Restarted after a crash (`resume`), it seals what its predecessor left (`continue_bag`), rebuilds
the statistics from the files already written, continues the bag in a new split file and reports
the ticks that reached no file as `recording_gaps` (the orchestrator holds the lockstep until this
recorder is ready, so what is lost is the dead one's unflushed chunk and the ticks run before the
hold).

With `foxglove_port` set (`run_formation.py --foxglove`), the recorder is also the run's live
Foxglove server (starshade_sim.live.foxglove_bridge): it hands each message's CDR bytes, as it
received them for the bag, to the channel of its topic with the bag's log time (the message's ROS
time) whenever a client is subscribed to that channel. The server runs in this process, so a
watched run has no extra DDS reader and no extra process.
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from rclpy.serialization import deserialize_message

from starshade_msgs_py.diagnostics import DiagMessage
from starshade_msgs_py.shell import NODE_SHELL_PARAMS
from starshade_msgs_py.stamps import TickSequence, ns_to_s, to_ros_ns, to_sim_ns
from starshade_msgs_py.topics import ALL_TOPICS, DIAGNOSTICS, NODE_ENV, NODE_RECORDER, SUBSCRIBERS
from starshade_msgs_py.types import RelativeAcceleration, RelativeState
from starshade_ros import messages as ros
from starshade_ros.node import GraphNode, message_class, run_node, wall_time
from starshade_sim.bag.reader import iter_mcap
from starshade_sim.bag.writer import BagWriter, continue_bag, sealed_splits
from starshade_sim.run.summary import RunStats, write_summary

if TYPE_CHECKING:
    from starshade_sim.live.foxglove_bridge import FoxgloveBridge

PER_TICK = tuple(t.name for t in ALL_TOPICS if t.name != DIAGNOSTICS.name)
_DRAIN_TIMEOUT_S = 5.0


class RecorderNode(GraphNode):
    """The recorder node: every topic to the bag, and the run statistics from the same messages."""
    defer_inputs = False     # it starts the chain (see GraphNode)

    def __init__(self):
        super().__init__(NODE_RECORDER, NODE_SHELL_PARAMS[NODE_RECORDER])
        p = self.params
        self.stats = RunStats(p['formation_distance_m'], p['targeting_radius_m'])
        self.counts = {t.name: 0 for t in ALL_TOPICS}
        self.t_ns = 0        # sim time of the latest tick
        # A tick's truth pair by stamp: a recorder working off a backlog (after its restart) may
        # take two ticks of one topic before the other topic's first.
        self._pending_relative: dict[int, RelativeState] = {}
        self._pending_accel: dict[int, RelativeAcceleration] = {}
        self._complete_ticks: int | None = None
        self._complete_since = 0.0
        self.finished = False
        self._closed = False
        self.classes = {t.name: message_class(t.type) for t in ALL_TOPICS}
        self.recording_gaps: list[dict] = []
        self._resumed_after_ns: int | None = None     # last tick the files already written hold
        split = None
        if p['resume'] and p['bag_path'] and p['storage'] == 'mcap':
            split = continue_bag(p['bag_path'], self.epoch_ns)
            self._resume_from(sealed_splits(Path(p['bag_path'])))
            split = split or None       # the predecessor died before creating the bag: a plain one
        self.writer = (BagWriter(p['bag_path'], p['storage'], epoch_ns=self.epoch_ns, split_index=split)
                       if p['bag_path'] else None)
        self.ticks = TickSequence(-1 if self._resumed_after_ns is None else self._resumed_after_ns)
        self.foxglove = self._start_foxglove(p['foxglove_port'])
        for topic in ALL_TOPICS:
            self.sub(topic.name, self._served(topic.name, self._callback(topic.name, self.classes[topic.name])),
                     raw=True)
        self.wall_timer(0.05, self._check_complete)

    def _callback(self, topic: str, cls):
        def on_message(raw: bytes) -> None:
            if self._closed:
                return      # heartbeats go on after the run's last tick closed the bag
            if topic == '/clock':
                # The bag's time base is the environment's ticks; a foreign /clock is recorded
                # as it came but moves nothing.
                t_ns = ros.from_time(deserialize_message(raw, cls).clock, self.epoch_ns)
                if self.ticks.problem(t_ns) is None:
                    if not self._started and self._resumed_after_ns is not None:
                        self._note_gap(t_ns)
                    self.mark_started()
                    self.t_ns = t_ns
                    self.tick_handled(self.t_ns)
            self.counts[topic] += 1
            if self.writer is not None:
                self.writer.write(topic, to_ros_ns(self.t_ns, self.epoch_ns), raw)
            self._feed(topic, raw, cls)
        return on_message

    def _start_foxglove(self, port: int) -> FoxgloveBridge | None:
        """The Foxglove server on `port` (None when off, -1, or when the port cannot be had: a live
        view never stops the recording)."""
        if port < 0:
            return None
        from starshade_sim.live.foxglove_bridge import FoxgloveBridge  # noqa: PLC0415  (only runs that serve it)
        try:
            bridge = FoxgloveBridge(port)
        except RuntimeError as e:     # foxglove-sdk's error (a port in use: 'Failed to bind port')
            self.get_logger().error(f'Foxglove server not started on port {port}: {e}')
            return None
        self.get_logger().info(f'Foxglove: ws://localhost:{bridge.port}')
        return bridge

    def _served(self, topic: str, on_message: Callable[[bytes], None]) -> Callable[[bytes], None]:
        """`on_message`, then (a Foxglove server running) the same bytes to the clients watching
        `topic`, at the log time the bag gives them."""
        if self.foxglove is None:
            return on_message

        def serve(raw: bytes) -> None:
            on_message(raw)
            if self.foxglove is not None:
                self.foxglove.log(topic, raw, to_ros_ns(self.t_ns, self.epoch_ns))
        return serve

    def _stop_foxglove(self) -> None:
        if self.foxglove is not None:
            self.foxglove.close()
            self.foxglove = None

    def _resume_from(self, files: list[Path]) -> None:
        """The statistics, counts and time of the bag files a dead predecessor wrote, as if this
        recorder had received their messages."""
        for m in iter_mcap(files, None):
            if m.topic == '/clock':
                self.t_ns = max(self.t_ns, to_sim_ns(m.log_ns, self.epoch_ns))
            self.counts[m.topic] += 1
            self._feed(m.topic, m.data, self.classes[m.topic])
        self._resumed_after_ns = self.t_ns if self.counts['/clock'] else -1

    def _note_gap(self, first_ns: int) -> None:
        """Record the ticks between the last one the statistics hold (a complete truth pair)
        and `first_ns`, the first this recorder hears: no bag file has them."""
        last_s = self.stats.last_t_s if self.stats.ticks else -1.0
        first_s = ns_to_s(first_ns)
        missing = round(first_s - last_s) - 1
        if missing > 0:
            self.recording_gaps.append({'from_s': last_s + 1.0, 'to_s': first_s - 1.0, 'ticks': missing})
        self.get_logger().warning(f'resumed recording at tick {first_s:.0f} s after {last_s:.0f} s: '
                                  f'{max(missing, 0)} ticks not recorded')

    def _feed(self, topic: str, raw: bytes, cls) -> None:
        if topic == '/truth/relative':
            relative = ros.relative_from_msg(deserialize_message(raw, cls), self.epoch_ns)
            self._pending_relative[relative.stamp_ns] = relative
            self._pair_truth(relative.stamp_ns)
        elif topic == '/truth/relative_accel':
            accel = ros.accel_from_msg(deserialize_message(raw, cls), self.epoch_ns)
            self._pending_accel[accel.stamp_ns] = accel
            self._pair_truth(accel.stamp_ns)
        elif topic == '/gnc/thruster_cmd':
            self.stats.add_thruster_command(ros.thruster_from_msg(deserialize_message(raw, cls), self.t_ns,
                                                                  self.epoch_ns))
        elif topic == '/diagnostics':
            diags = ros.diagnostics_from_msg(deserialize_message(raw, cls), self.epoch_ns)
            self.stats.add_diagnostics(diags)
            for d in diags:
                if d.name == NODE_ENV and d.message == DiagMessage.RUN_COMPLETE:
                    self._complete_ticks = int(d.values.get('ticks', '0'))
                    self._complete_since = wall_time()

    def _pair_truth(self, stamp_ns: int) -> None:
        if stamp_ns in self._pending_relative and stamp_ns in self._pending_accel:
            self.stats.add_truth(self._pending_relative.pop(stamp_ns), self._pending_accel.pop(stamp_ns))

    def extra_ready_condition(self) -> bool:
        """A node-specific condition for reporting ready (True by default)."""
        # Every topic must have its publisher matched before tick 0, or its first messages are lost.
        return all(sub.get_publisher_count() > 0 for sub in self.input_subscriptions
                   if sub.topic_name in SUBSCRIBERS and sub.topic_name != DIAGNOSTICS.name)

    def _check_complete(self) -> None:
        if self._complete_ticks is None:
            return
        unrecorded = sum(g['ticks'] for g in self.recording_gaps)
        have_all = all(self.counts[t] >= self._complete_ticks - unrecorded for t in PER_TICK)
        if have_all or wall_time() - self._complete_since > _DRAIN_TIMEOUT_S:
            self.close()
            self.finished = True

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop_foxglove()
        if self.writer is not None:
            self.writer.close()
        if self.params['stats_path']:
            out = self.stats.summary()
            out['bag_messages'] = dict(self.counts)
            out['recording_gaps'] = list(self.recording_gaps)
            write_summary(Path(self.params['stats_path']), out)


def main(args=None) -> int:
    """Command line entry point; returns the exit code."""
    # rclpy turns SIGINT and SIGTERM into a shutdown of spin; run_node then calls close().
    return run_node(RecorderNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
