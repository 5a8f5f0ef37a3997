"""Steps per second of ``sim_node`` in lockstep with an instant responder (a benchmark, needs ROS).

Starts the installed ``sim_node`` as its own process, answers every state at once with a fixed
action over real DDS, and reports the median rate over several windows as JSON on stdout.
Run: ``scripts/bench_sim [--robot ant] [--steps 3000] [--windows 5] [--param scene_rate:=0]``.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import time

import rclpy
from gn_interfaces.msg import Action, RobotState
from rclpy.node import Node

from gn_ros.hot_path import HotPathExecutor
from gn_ros.node_tools import ACTION_QOS, STATE_QOS
from gn_tools.jsonio import dumps
from gn_tools.progress import ProgressTracker


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far (Linux /proc): robust to other load, unlike a rate."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as stat:
        fields = stat.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Responder(Node):
    def __init__(self, action_dim: int) -> None:
        super().__init__("lockstep_responder")
        self.publisher = self.create_publisher(Action, "gn_sim/action", ACTION_QOS)
        self.action = [0.3] * action_dim
        self.answered: set[tuple[int, int]] = set()
        self.stamps: list[float] = []
        self.cpu_marks: dict[int, float] = {}
        self.sim_pid = 0
        self.subscription = self.create_subscription(RobotState, "gn_sim/state", self.on_state, STATE_QOS)

    def on_state(self, msg: RobotState) -> None:
        key = (msg.episode, msg.step)
        if key in self.answered or msg.terminated or msg.truncated:
            return
        self.answered.add(key)
        self.stamps.append(time.perf_counter())
        if len(self.stamps) in self.cpu_marks:
            self.cpu_marks[len(self.stamps)] = cpu_seconds(self.sim_pid)
        self.publisher.publish(Action(episode=msg.episode, step=msg.step, action=self.action))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="half_cheetah", choices=("half_cheetah", "ant"))
    parser.add_argument("--steps", type=int, default=3000, help="control steps to time (after 200 warm-up)")
    parser.add_argument("--windows", type=int, default=5, help="the rate is the median over this many windows")
    parser.add_argument(
        "--param", action="append", default=[], metavar="NAME:=VALUE", help="a sim_node parameter (repeatable)"
    )
    args = parser.parse_args()
    params = [arg for item in args.param for arg in ("-p", item)]
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    executable = os.path.join(os.environ["GN_REPO"], "ros2_ws/install/gn_sim/lib/gn_sim/sim_node")
    sim = subprocess.Popen(
        [executable, "--ros-args", "-p", f"robot:={args.robot}", *params],
        stdout=subprocess.DEVNULL,
        start_new_session=True,
    )
    rclpy.init()
    responder = Responder(6 if args.robot == "half_cheetah" else 8)
    # the responder answers on the fast path too, so that the simulator is what is measured
    executor = HotPathExecutor(responder.subscription)
    executor.add_node(responder)
    tracker = ProgressTracker(200 + args.steps, phase="warm-up")  # on stderr: stdout is the JSON result
    responder.sim_pid = sim.pid
    responder.cpu_marks = {200: 0.0, 200 + args.steps: 0.0}  # CPU of the sim over the timed steps
    try:
        deadline = time.monotonic() + 120 + args.steps / 20
        while len(responder.stamps) < 200 + args.steps and time.monotonic() < deadline:
            if sim.poll() is not None:
                raise SystemExit(f"sim_node exited with status {sim.returncode} (see its messages above)")
            executor.spin_once(timeout_sec=0.1)
            if len(responder.stamps) - tracker.state.done >= 50:
                phase = "warm-up" if len(responder.stamps) < 200 else "timing"
                tracker.advance(len(responder.stamps) - tracker.state.done, phase=phase)
    finally:
        tracker.close()
        if sim.poll() is None:
            os.killpg(sim.pid, signal.SIGTERM)
            sim.wait(10)
    if len(responder.stamps) < 200 + args.steps:
        raise SystemExit(f"only {len(responder.stamps)} of {200 + args.steps} steps before the deadline")
    stamps = responder.stamps[200:]
    size = max(1, len(stamps) // args.windows)
    rates = [
        (size - 1) / (stamps[i + size - 1] - stamps[i]) for i in range(0, len(stamps) - size + 1, size) if size > 1
    ]
    print(
        dumps(
            {
                "robot": args.robot,
                "params": args.param,
                "steps": len(stamps),
                "steps_per_second_median": statistics.median(rates),
                "window_rates": [round(r, 1) for r in rates],
                "sim_cpu_ms_per_step": round(
                    1000 * (responder.cpu_marks[200 + args.steps] - responder.cpu_marks[200]) / args.steps, 4
                ),
            }
        )
    )
    responder.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
