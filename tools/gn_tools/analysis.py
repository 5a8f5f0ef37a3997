"""Analyse a run's bag: ``summary.json`` and PNG plots (``scripts/analyze BAG [--out DIR]``). ROS-free.

Reads a rosbag2 bag (ours from :mod:`gn_tools.recorder`, or one made by ``ros2 bag record``) with
rosbags' ``AnyReader`` (type definitions embedded in the bag, else Jazzy + gn_interfaces), in
receive-time order. Everything below is computed from the messages alone
(:func:`summarize` takes plain records, so a test can recompute it from what it wrote).

Definitions
-----------
- **Global step** k: distinct control-step states of ``gn_sim/state`` in bag order
  (:mod:`gn_tools.steps`); r_k is the ``reward`` of the k-th one. Any other message gets the
  global step reached when it was received (the number of control steps before it).
- **Episode return**: the sum of r over one episode's control steps (an episode is a run of
  states with the same ``episode``); it ended ``truncated``/``terminated`` (complete), by a
  reset (``reset``/``set_terrain``: incomplete) or is still ``running`` at the bag's end.
- **Windowed return** R(k) = (r_{k-W+1} + ... + r_k) * L / W for k >= W: the mean reward of the
  last W control steps times the episode length L, i.e. the return an episode would get at that
  reward rate. W is ``--window`` (default L). L is ``--episode-steps``, else the step count at
  which episodes were truncated in the bag, else 1000. Episode boundaries do not break windows.
- **Fault** events: every change of ``gn_sim/faults`` after the first message (joint strengths,
  perturbed bodies and wrenches, terrain, terrain seed; ``remaining_seconds`` counting down is no
  change). An event is an *onset* if it adds or worsens a fault (a strength goes down, a body gets
  a wrench or a different one, the terrain changes), else a *relief*. Its step f is the global
  step when it was received.
- Per event: **pre-fault return** = R(f) (needs f >= W); the post-fault windows are the W-step
  windows entirely after f and not after the next onset f2 (k in [f + W, f2], or to the last step);
  **lowest** = min R(k) over them; **threshold** = pre - (1 - fraction) * |pre| (fraction 0.8:
  80 % of a positive pre-fault return, and as far below a negative one). If no post-fault window
  is below the threshold: ``not degraded`` (steps_to_recover 0). Otherwise, from the first window
  below it, the first later window at or above it is the recovery: ``steps_to_recover`` = k - f;
  if there is none: ``not recovered`` (before the next onset or the bag's end).
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import sys
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gn_tools.contract import DIAGNOSTICS_TOPIC, FAULTS_TOPIC, STATE_TOPIC, WEIGHTS_TOPIC, resolve
from gn_tools.steps import StepCounter

DEFAULT_EPISODE_STEPS = 1000
STATE_TYPE = "gn_interfaces/msg/RobotState"
DEFAULT_FRACTION = 0.8


# --- records (plain data, from a bag or from a test) --------------------------------------
@dataclass(frozen=True)
class StateRecord:
    t: int
    """Receive time, ns."""
    episode: int
    step: int
    reward: float
    terminated: bool = False
    truncated: bool = False


@dataclass(frozen=True)
class FaultRecord:
    t: int
    joints: tuple[tuple[str, float], ...] = ()
    """(joint name, strength) of every actuated joint."""
    perturbations: tuple[tuple[str, tuple[float, ...]], ...] = ()
    """(body, (fx, fy, fz, tx, ty, tz)) of every wrench in force."""
    terrain: str = "flat"
    terrain_seed: int = 0

    def key(self) -> tuple:
        """What counts as a change (no time, no remaining_seconds)."""
        return (self.joints, tuple(sorted(self.perturbations)), self.terrain, self.terrain_seed)


@dataclass(frozen=True)
class WeightsRecord:
    t: int
    version: int
    architecture: str = ""
    dataset_size: int = 0
    train_loss: float = math.nan
    validation_loss: float = math.nan


@dataclass(frozen=True)
class DiagnosticRecord:
    t: int
    name: str
    hardware_id: str
    values: Mapping[str, str] = field(default_factory=dict)


@dataclass
class BagData:
    """What the analysis needs from a bag."""

    states: list[StateRecord] = field(default_factory=list)
    faults: list[FaultRecord] = field(default_factory=list)
    weights: list[WeightsRecord] = field(default_factory=list)
    diagnostics: list[DiagnosticRecord] = field(default_factory=list)
    topics: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Every topic of the bag: type and message count."""
    path: str = ""
    start_ns: int = 0
    end_ns: int = 0


# --- reading ------------------------------------------------------------------------------
def _find_topic(names: Sequence[str], relative: str, namespace: str) -> str | None:
    full = resolve(relative, namespace)
    if full in names:
        return full
    matches = [n for n in names if n.endswith("/" + relative)]
    return matches[0] if len(matches) == 1 else None


def read_bag(path: Path | str, namespace: str = "/", progress_period: float = 5.0) -> BagData:
    """Records of the analysed topics of a bag, in receive-time order."""
    from rosbags.highlevel import AnyReader

    from gn_tools.bagtypes import build_typestore, deserialize_cdr, robot_state_fields

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"bag {path} does not exist")
    data = BagData(path=str(path))
    with AnyReader([path], default_typestore=build_typestore()) as reader:
        names = sorted({c.topic for c in reader.connections})
        for connection in reader.connections:
            entry = data.topics.setdefault(connection.topic, {"type": connection.msgtype, "count": 0})
            entry["count"] += connection.msgcount
        wanted = {
            _find_topic(names, rel, namespace): rel
            for rel in (STATE_TOPIC, FAULTS_TOPIC, WEIGHTS_TOPIC, DIAGNOSTICS_TOPIC)
        }
        wanted.pop(None, None)
        connections = [c for c in reader.connections if c.topic in wanted]
        data.start_ns, data.end_ns = reader.start_time, reader.end_time
        total = sum(c.msgcount for c in connections)
        last_report, done = time.monotonic(), 0
        for connection, stamp, raw in reader.messages(connections=connections):
            if progress_period > 0 and time.monotonic() - last_report > progress_period:
                last_report = time.monotonic()
                print(f"[analyze] read {done}/{total} messages", file=sys.stderr, flush=True)
            done += 1
            kind = wanted[connection.topic]
            fields = robot_state_fields(raw) if kind == STATE_TOPIC and connection.msgtype == STATE_TYPE else None
            if fields is not None:
                data.states.append(StateRecord(stamp, *fields))
                continue
            msg = deserialize_cdr(reader.typestore, raw, connection.msgtype)
            if kind == STATE_TOPIC:
                data.states.append(
                    StateRecord(
                        stamp,
                        int(msg.episode),
                        int(msg.step),
                        float(msg.reward),
                        bool(msg.terminated),
                        bool(msg.truncated),
                    )
                )
            elif kind == FAULTS_TOPIC:
                data.faults.append(
                    FaultRecord(
                        stamp,
                        tuple(zip(msg.joint_names, map(float, msg.joint_strengths))),
                        tuple(
                            (body, (w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z))
                            for body, w in zip(msg.perturbed_bodies, msg.wrenches)
                        ),
                        msg.terrain,
                        int(msg.terrain_seed),
                    )
                )
            elif kind == WEIGHTS_TOPIC:
                data.weights.append(
                    WeightsRecord(
                        stamp,
                        int(msg.version),
                        msg.architecture,
                        int(msg.dataset_size),
                        float(msg.train_loss),
                        float(msg.validation_loss),
                    )
                )
            else:
                for status in msg.status:
                    values = {kv.key: kv.value for kv in status.values}
                    data.diagnostics.append(DiagnosticRecord(stamp, status.name, status.hardware_id, values))
    return data


# --- computing ----------------------------------------------------------------------------
@dataclass
class Timeline:
    """Control steps in order: reward and receive time of global step k at index k - 1."""

    rewards: list[float] = field(default_factory=list)
    times: list[int] = field(default_factory=list)
    episodes: list[dict[str, Any]] = field(default_factory=list)

    def step_at(self, t: int) -> int:
        """Global step reached at receive time ``t`` (control steps received at or before it)."""
        return bisect.bisect_right(self.times, t)


def build_timeline(states: Sequence[StateRecord]) -> Timeline:
    """Control-step rewards and episodes from states in receive order (repeats dropped)."""
    timeline = Timeline()
    counter = StepCounter()
    current: dict[str, Any] | None = None
    for state in states:
        if not counter.update(state.episode, state.step):
            continue
        if current is None or state.episode != current["episode"]:
            if current is not None and current["end"] == "running":
                current["end"] = "reset"
            current = {
                "episode": state.episode,
                "start_step": counter.global_step - (state.step >= 1),
                "end_step": counter.global_step,
                "steps": 0,
                "return": 0.0,
                "end": "running",
            }
            timeline.episodes.append(current)
        if state.step >= 1:
            timeline.rewards.append(state.reward)
            timeline.times.append(state.t)
            current["steps"] += 1
            current["return"] += state.reward
            current["end_step"] = counter.global_step
        if state.terminated or state.truncated:
            current["end"] = "terminated" if state.terminated else "truncated"
    for episode in timeline.episodes:
        episode["complete"] = episode["end"] in ("terminated", "truncated")
    return timeline


def infer_episode_steps(states: Sequence[StateRecord]) -> int | None:
    """The most common step count at which episodes were truncated, if any were."""
    counts = Counter(s.step for s in states if s.truncated and not s.terminated)
    return counts.most_common(1)[0][0] if counts else None


def windowed_returns(rewards: Sequence[float], window: int, episode_steps: int) -> list[float | None]:
    """R(k) for k = 0..N (index k; None where k < window): mean of the last ``window`` rewards x L."""
    prefix = [0.0]
    for reward in rewards:
        prefix.append(prefix[-1] + reward)
    scale = episode_steps / window
    return [None if k < window else (prefix[k] - prefix[k - window]) * scale for k in range(len(prefix))]


def fault_events(faults: Sequence[FaultRecord], timeline: Timeline) -> list[dict[str, Any]]:
    """Every change of the fault status after the first message (see the module docstring)."""
    events: list[dict[str, Any]] = []
    previous: FaultRecord | None = None
    for record in faults:
        if previous is not None and record.key() != previous.key():
            changes, onset = describe_change(previous, record)
            events.append(
                {
                    "global_step": timeline.step_at(record.t),
                    "t": record.t,
                    "kind": "onset" if onset else "relief",
                    "changes": changes,
                }
            )
        if previous is None or record.key() != previous.key():
            previous = record
    return events


def describe_change(before: FaultRecord, after: FaultRecord) -> tuple[list[str], bool]:
    """Readable changes and whether any adds or worsens a fault."""
    changes: list[str] = []
    onset = False
    old_joints, new_joints = dict(before.joints), dict(after.joints)
    for joint, strength in new_joints.items():
        old = old_joints.get(joint, 1.0)
        if strength != old:
            changes.append(f"{joint} strength {old:g} -> {strength:g}")
            onset |= strength < old
    old_bodies, new_bodies = dict(before.perturbations), dict(after.perturbations)
    for body, wrench in new_bodies.items():
        if old_bodies.get(body) != wrench:
            force, torque = ",".join(f"{v:g}" for v in wrench[:3]), ",".join(f"{v:g}" for v in wrench[3:])
            changes.append(f"wrench on {body}: force {force} N, torque {torque} N m")
            onset = True
    for body in old_bodies:
        if body not in new_bodies:
            changes.append(f"wrench on {body} removed")
    if (before.terrain, before.terrain_seed) != (after.terrain, after.terrain_seed):
        changes.append(
            f"terrain {before.terrain} (seed {before.terrain_seed}) -> {after.terrain} (seed {after.terrain_seed})"
        )
        onset = True
    return changes, onset


def recovery(
    events: list[dict[str, Any]], returns: Sequence[float | None], window: int, fraction: float
) -> list[dict[str, Any]]:
    """Add pre-fault return, lowest after, threshold and recovery to each event (module docstring)."""
    last = len(returns) - 1
    onsets = [e["global_step"] for e in events if e["kind"] == "onset"]
    results = []
    for index, event in enumerate(events):
        f = event["global_step"]
        later = [s for s in onsets if s > f]
        end = later[0] if later else last
        result = dict(
            event,
            index=index,
            window_end_step=end,
            pre_fault_return=None,
            threshold=None,
            lowest_return_after=None,
            lowest_at_step=None,
            recovered=None,
            steps_to_recover=None,
        )
        pre = returns[f] if 0 <= f <= last else None
        post = [(k, returns[k]) for k in range(f + window, end + 1) if returns[k] is not None]
        if pre is None:
            result["status"] = f"no baseline (fewer than {window} steps before the fault)"
        elif not post:
            result["status"] = f"no post-fault window (fewer than {window} steps before the next fault or the end)"
        else:
            threshold = pre - (1.0 - fraction) * abs(pre)
            lowest_k, lowest = min(post, key=lambda kr: kr[1])
            result.update(
                pre_fault_return=pre, threshold=threshold, lowest_return_after=lowest, lowest_at_step=lowest_k
            )
            below = next((i for i, (_, r) in enumerate(post) if r < threshold), None)
            if below is None:
                result.update(recovered=True, steps_to_recover=0, status="not degraded")
            else:
                back = next((k for k, r in post[below + 1 :] if r >= threshold), None)
                if back is None:
                    result.update(recovered=False, status="not recovered")
                else:
                    result.update(recovered=True, steps_to_recover=back - f, status="recovered")
        results.append(result)
    return results


def _float(value: str | None) -> float | None:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def diagnostics_series(data: BagData, timeline: Timeline, key: str) -> list[tuple[int, float, str]]:
    """(global step, value, status name) of every diagnostics status that has ``key``."""
    series = []
    for record in data.diagnostics:
        value = _float(record.values.get(key))
        if value is not None:
            series.append((timeline.step_at(record.t), value, record.name))
    return series


def _median(values: Sequence[float]) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    middle = len(ordered) // 2
    return ordered[middle] if len(ordered) % 2 else (ordered[middle - 1] + ordered[middle]) / 2


def summarize(
    data: BagData,
    window: int | None = None,
    episode_steps: int | None = None,
    fraction: float = DEFAULT_FRACTION,
) -> dict[str, Any]:
    """The summary (JSON-ready) of a bag's records; see the module docstring for every definition."""
    inferred = infer_episode_steps(data.states)
    if episode_steps is not None:
        length, length_source = episode_steps, "argument"
    elif inferred is not None:
        length, length_source = inferred, "truncated states in the bag"
    else:
        length, length_source = DEFAULT_EPISODE_STEPS, "default"
    window = window or length
    if window < 1 or length < 1 or not 0 < fraction <= 1:
        raise ValueError("window and episode_steps must be >= 1 and fraction in (0, 1]")
    timeline = build_timeline(data.states)
    returns = windowed_returns(timeline.rewards, window, length)
    events = recovery(fault_events(data.faults, timeline), returns, window, fraction)
    for event in events:
        event["time_s"] = (event.pop("t") - data.start_ns) / 1e9 if data.start_ns else None
    complete = [e for e in timeline.episodes if e["complete"]]
    weights = [
        {
            "global_step": timeline.step_at(w.t),
            "version": w.version,
            "dataset_size": w.dataset_size,
            "train_loss": w.train_loss,
            "validation_loss": w.validation_loss,
        }
        for w in data.weights
    ]
    p50 = [v for _, v, _ in diagnostics_series(data, timeline, "plan_ms_p50")]
    p99 = [v for _, v, _ in diagnostics_series(data, timeline, "plan_ms_p99")]
    modes = [r.values["mode"] for r in data.diagnostics if "plan_ms_p50" in r.values and "mode" in r.values]
    summary = {
        "bag": data.path,
        "duration_s": (data.end_ns - data.start_ns) / 1e9 if data.end_ns else 0.0,
        "topics": data.topics,
        "definitions": {
            "global_step": "distinct control-step states (step >= 1) of gn_sim/state in bag order",
            "windowed_return": "R(k) = sum of the last `window` rewards * episode_steps / window",
            "pre_fault_return": "R(f) at the fault's global step f",
            "lowest_return_after": "min R(k) over windows entirely after f, up to the next onset or the end",
            "threshold": "pre - (1 - fraction) * |pre|",
            "steps_to_recover": "k - f for the first window >= threshold after the first one below it",
        },
        "parameters": {
            "window": window,
            "episode_steps": length,
            "episode_steps_source": length_source,
            "fraction": fraction,
        },
        "total_steps": len(timeline.rewards),
        "episodes": timeline.episodes,
        "complete_episodes": len(complete),
        "mean_complete_return": sum(e["return"] for e in complete) / len(complete) if complete else None,
        "faults": events,
        "model": {
            "weights_messages": len(weights),
            "final": weights[-1] if weights else None,
            "weights": weights,
        },
        "planning": {
            "samples": len(p50),
            "plan_ms_p50_median": _median(p50),
            "plan_ms_p99_median": _median(p99),
            "plan_ms_p99_max": max(p99) if p99 else None,
            "last_mode": modes[-1] if modes else None,
        },
    }
    return _json_safe(summary)


def _json_safe(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


# --- plotting -----------------------------------------------------------------------------
def _fault_lines(axes: Any, events: Sequence[Mapping[str, Any]], label: bool = False) -> None:
    for event in events:
        color = "tab:red" if event["kind"] == "onset" else "tab:green"
        axes.axvline(event["global_step"], color=color, linestyle="--", linewidth=1, alpha=0.8)
        if label:
            text = "; ".join(event["changes"])[:60]
            axes.annotate(
                text,
                (event["global_step"], 1.0),
                xycoords=("data", "axes fraction"),
                rotation=90,
                fontsize=7,
                va="top",
                ha="right",
                color=color,
            )


def _legend(axes: Any, loc: str) -> None:
    if axes.get_legend_handles_labels()[0]:
        axes.legend(loc=loc, fontsize=8)


def plot(data: BagData, summary: Mapping[str, Any], out_dir: Path) -> list[str]:
    """Write the PNG plots; returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    events = summary["faults"]
    window, length = summary["parameters"]["window"], summary["parameters"]["episode_steps"]
    timeline = build_timeline(data.states)
    written = []

    def save(figure: Any, name: str) -> None:
        figure.tight_layout()
        figure.savefig(out_dir / name, dpi=110)
        plt.close(figure)
        written.append(name)

    # 1. episode returns
    figure, axes = plt.subplots(figsize=(9, 4))
    for complete, marker, text in ((True, "o", "complete"), (False, "x", "cut short / running")):
        points = [(e["end_step"], e["return"]) for e in summary["episodes"] if e["complete"] == complete]
        if points:
            axes.plot(*zip(*points), marker, label=f"{text} episodes", markersize=4)
    _fault_lines(axes, events, label=True)
    axes.set(xlabel="global step", ylabel="episode return", title="Episode return (at the episode's last step)")
    _legend(axes, "lower right")
    axes.grid(alpha=0.3)
    save(figure, "episode_returns.png")

    # 2. reward per step and windowed return with fault markers
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    steps = list(range(1, len(timeline.rewards) + 1))
    if steps:
        top.plot(steps, timeline.rewards, linewidth=0.4, color="0.6", label="reward per step")
        returns = windowed_returns(timeline.rewards, window, length)
        ks = [k for k, r in enumerate(returns) if r is not None]
        if ks:
            top.plot(ks, [returns[k] / length for k in ks], color="tab:blue", label=f"mean over {window} steps")
            bottom.plot(ks, [returns[k] for k in ks], color="tab:blue", label="windowed return R(k)")
    for event in events:
        if event["pre_fault_return"] is not None:
            end = event["window_end_step"]
            bottom.hlines(event["threshold"], event["global_step"], end, colors="tab:orange", linestyles=":")
            if event["steps_to_recover"]:
                k = event["global_step"] + event["steps_to_recover"]
                bottom.plot([k], [event["threshold"]], "v", color="tab:green")
    _fault_lines(top, events, label=True)
    _fault_lines(bottom, events)
    top.set(ylabel="reward", title="Reward per control step (dashed: faults; red onset, green relief)")
    bottom.set(
        xlabel="global step",
        ylabel=f"R(k) (x {length} steps)",
        title=f"Windowed return, recovery threshold ({summary['parameters']['fraction']:.0%}) dotted",
    )
    for axes in (top, bottom):
        axes.grid(alpha=0.3)
        _legend(axes, "lower right")
    save(figure, "reward.png")

    # 3. model
    figure, axes = plt.subplots(figsize=(9, 4))
    weights = summary["model"]["weights"]
    if weights:
        x = [w["global_step"] for w in weights]
        for key, style in (("validation_loss", "o-"), ("train_loss", ".--")):
            ys = [w[key] for w in weights]
            if any(y is not None for y in ys):
                axes.plot(x, [math.nan if y is None else y for y in ys], style, markersize=3, label=key)
        if all(w["validation_loss"] and w["validation_loss"] > 0 for w in weights):
            axes.set_yscale("log")
        twin = axes.twinx()
        versions = [w["version"] for w in weights]
        end = max(summary["total_steps"], x[-1])
        twin.step([*x, end], [*versions, versions[-1]], where="post", color="tab:purple", label="weights version")
        twin.set_ylabel("weights version")
        twin.legend(loc="upper center", fontsize=8)
    else:
        series = diagnostics_series(data, timeline, "validation_loss")
        if series:
            axes.plot([s for s, _, _ in series], [v for _, v, _ in series], ".", label="validation_loss (diagnostics)")
        else:
            axes.text(
                0.5, 0.5, "no gn_model/weights or model diagnostics in the bag", ha="center", transform=axes.transAxes
            )
    _fault_lines(axes, events)
    axes.set(xlabel="global step", ylabel="loss", title="Model validation loss and weights version")
    axes.grid(alpha=0.3)
    _legend(axes, "upper right")
    save(figure, "model.png")

    # 4. planning time
    figure, axes = plt.subplots(figsize=(9, 4))
    any_series = False
    for key in ("plan_ms_p50", "plan_ms_p99"):
        series = diagnostics_series(data, timeline, key)
        if series:
            any_series = True
            axes.plot([s for s, _, _ in series], [v for _, v, _ in series], ".-", markersize=3, label=key)
    if not any_series:
        axes.text(0.5, 0.5, "no gn_mpc planning diagnostics in the bag", ha="center", transform=axes.transAxes)
    else:
        _legend(axes, "upper right")
    _fault_lines(axes, events)
    axes.set(xlabel="global step", ylabel="ms", title="Planning time per control step (gn_mpc diagnostics)")
    axes.grid(alpha=0.3)
    save(figure, "planning.png")
    return written


# --- entry points ---------------------------------------------------------------------------
def analyze(
    bag: Path | str,
    out_dir: Path | str | None = None,
    window: int | None = None,
    episode_steps: int | None = None,
    fraction: float = DEFAULT_FRACTION,
    namespace: str = "/",
    plots: bool = True,
) -> dict[str, Any]:
    """Read ``bag``, write ``summary.json`` (and plots) into ``out_dir``; returns the summary."""
    bag = Path(bag)
    out = Path(out_dir) if out_dir is not None else bag.parent / f"{bag.name}_analysis"
    data = read_bag(bag, namespace)
    summary = summarize(data, window, episode_steps, fraction)
    out.mkdir(parents=True, exist_ok=True)
    summary["plots"] = plot(data, summary, out) if plots else []
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def report(summary: Mapping[str, Any]) -> str:
    """A few readable lines about a summary."""
    lines = [
        f"{summary['total_steps']} control steps, {len(summary['episodes'])} episodes "
        f"({summary['complete_episodes']} complete, mean return {_fmt(summary['mean_complete_return'])}); "
        f"window {summary['parameters']['window']}, episode length {summary['parameters']['episode_steps']}",
    ]
    for event in summary["faults"]:
        recovered = (
            f"recovered in {event['steps_to_recover']} steps" if event["status"] == "recovered" else event["status"]
        )
        lines.append(
            f"  step {event['global_step']} {event['kind']}: {'; '.join(event['changes'])}: "
            f"pre {_fmt(event['pre_fault_return'])}, "
            f"lowest {_fmt(event['lowest_return_after'])}, {recovered}"
        )
    final = summary["model"]["final"]
    if final:
        lines.append(f"model: weights v{final['version']}, validation loss {_fmt(final['validation_loss'])}")
    planning = summary["planning"]
    if planning["samples"]:
        lines.append(
            f"planning: p50 {_fmt(planning['plan_ms_p50_median'])} ms, p99 max {_fmt(planning['plan_ms_p99_max'])} ms"
        )
    return "\n".join(lines)


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.4g}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="scripts/analyze",
        description="Summarise a run's bag: summary.json and PNG plots (episode return, reward with faults, "
        "model loss, planning time, recovery after each fault).",
    )
    parser.add_argument("bag", type=Path, help="rosbag2 directory (ours or from ros2 bag record)")
    parser.add_argument("--out", type=Path, help="output directory (default: <bag>_analysis next to the bag)")
    parser.add_argument("--window", type=int, help="W: steps per windowed return (default: the episode length)")
    parser.add_argument("--episode-steps", type=int, help="L: episode length (default: inferred, else 1000)")
    parser.add_argument("--fraction", type=float, default=DEFAULT_FRACTION, help="recovery level (default 0.8)")
    parser.add_argument("--namespace", default="/", help="namespace the stack ran in")
    parser.add_argument("--no-plots", action="store_true", help="only summary.json")
    args = parser.parse_args(argv)
    try:
        summary = analyze(
            args.bag, args.out, args.window, args.episode_steps, args.fraction, args.namespace, plots=not args.no_plots
        )
    except (FileNotFoundError, ValueError) as error:
        print(f"[analyze] ERROR: {error}", file=sys.stderr)
        return 2
    except Exception as error:  # noqa: BLE001 (a broken bag: say which, without a traceback wall)
        print(f"[analyze] ERROR: cannot read {args.bag}: {type(error).__name__}: {error}", file=sys.stderr)
        return 2
    out = args.out or args.bag.parent / f"{args.bag.name}_analysis"
    print(report(summary))
    print(f"wrote {out / 'summary.json'}" + (f" and {', '.join(summary['plots'])}" if summary["plots"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
