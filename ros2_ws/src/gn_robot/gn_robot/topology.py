"""The robot as a graph (paper section 3.1): links are nodes, each actuated joint two directed edges.

:class:`RobotTopology` is plain data (names and node indices), read from MJCF text with the
standard library's XML parser, so that the model and the planner know the graph without MuJoCo.
:class:`gn_robot.physics.Physics` maps it to MuJoCo ids; a test checks that both readings agree.

Nodes are the root body and every body of its kinematic tree that a hinge or slide joint moves,
in MJCF (depth-first) order; bodies outside the robot's tree (terrain blocks) are never nodes. An
unnamed body is called after its first joint (``"ankle_1_link"``). Edge ``j < J`` is joint ``j``
from its parent node to its child node (direction +1), edge ``J + j`` the same joint from child to
parent (direction -1).
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from typing import Any

from gn_robot.layout import JOINT_FEATURES, NODE_FEATURES
from gn_robot.robots import ROBOTS, robot_spec

_MOVING_JOINT_TYPES = ("hinge", "slide")


@dataclass(frozen=True)
class RobotTopology:
    """The fixed graph of one robot. Plain tuples: stored inside serialised models and compared."""

    robot: str
    """Robot name (``half_cheetah`` / ``ant``)."""
    body_names: tuple[str, ...]
    """Node names, state order."""
    joint_names: tuple[str, ...]
    """Actuated joints, actuator order (one edge pair per joint)."""
    joint_parent_nodes: tuple[int, ...]
    """Node index of the parent link of each joint (the nearest ancestor that is a node)."""
    joint_child_nodes: tuple[int, ...]
    """Node index of the link each joint moves."""

    def __post_init__(self) -> None:
        joints = len(self.joint_names)
        if len(self.joint_parent_nodes) != joints or len(self.joint_child_nodes) != joints:
            raise ValueError("one parent and one child node per joint")
        nodes = range(len(self.body_names))
        if any(node not in nodes for node in (*self.joint_parent_nodes, *self.joint_child_nodes)):
            raise ValueError("joint node index out of range")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> RobotTopology:
        return cls(**{key: tuple(value) if isinstance(value, list) else value for key, value in values.items()})

    def to_dict(self) -> dict[str, Any]:
        return {
            "robot": self.robot,
            "body_names": list(self.body_names),
            "joint_names": list(self.joint_names),
            "joint_parent_nodes": list(self.joint_parent_nodes),
            "joint_child_nodes": list(self.joint_child_nodes),
        }

    @property
    def num_nodes(self) -> int:
        return len(self.body_names)

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def num_edges(self) -> int:
        return 2 * len(self.joint_names)

    @property
    def state_dim(self) -> int:
        """S = 13 N + 2 J: 103 for half_cheetah, 133 for ant."""
        return NODE_FEATURES * self.num_nodes + JOINT_FEATURES * self.num_joints

    @property
    def action_dim(self) -> int:
        return self.num_joints

    @property
    def senders(self) -> tuple[int, ...]:
        """[E] parent->child edges first, then child->parent."""
        return self.joint_parent_nodes + self.joint_child_nodes

    @property
    def receivers(self) -> tuple[int, ...]:
        """[E]"""
        return self.joint_child_nodes + self.joint_parent_nodes

    @property
    def edge_joints(self) -> tuple[int, ...]:
        """[E] the joint of each edge."""
        return tuple(range(self.num_joints)) * 2

    @property
    def edge_directions(self) -> tuple[float, ...]:
        """[E] +1 parent->child, -1 child->parent."""
        return (1.0,) * self.num_joints + (-1.0,) * self.num_joints


def robot_from_body_names(names: set[str]) -> str:
    """``"half_cheetah"``, ``"ant"`` or ``"unknown"``, told apart by their body names."""
    if {"bthigh", "fthigh"} <= names:
        return "half_cheetah"
    if {"aux_1", "aux_4"} <= names:
        return "ant"
    return "unknown"


@dataclass(frozen=True)
class _Body:
    element: ElementTree.Element
    parent: int  # index into the body list; -1: the world
    joints: tuple[tuple[str, str], ...]  # (name, type)


def _joints_of(element: ElementTree.Element) -> tuple[tuple[str, str], ...]:
    joints = []
    for child in element:
        if child.tag == "freejoint":
            joints.append((child.get("name", ""), "free"))
        elif child.tag == "joint":
            joints.append((child.get("name", ""), child.get("type", "hinge")))
    return tuple(joints)


def _bodies(worldbody: ElementTree.Element) -> list[_Body]:
    """Every body in MuJoCo's order (depth-first, document order), with its parent's index.

    Iterative, so that any nesting depth (the text comes from the network) is read without recursion.
    """
    bodies: list[_Body] = []
    stack: list[tuple[ElementTree.Element, int]] = [(child, -1) for child in reversed(worldbody)]
    while stack:
        element, parent = stack.pop()
        if element.tag != "body":
            continue
        bodies.append(_Body(element, parent, _joints_of(element)))
        stack.extend((child, len(bodies) - 1) for child in reversed(element))
    return bodies


def topology_from_mjcf(xml: str) -> RobotTopology:
    """Graph of the robot described by MJCF text (``gn_sim/robot_description``); ValueError if none.

    Reads what Gymnasium's assets (and the simulator's terrain edits of them) use: nested
    ``<body>`` elements, ``<joint type=...>`` (default hinge) / ``<freejoint>``, and actuators
    naming a ``joint``.
    """
    try:
        root = ElementTree.fromstring(xml)
    except ElementTree.ParseError as error:
        raise ValueError(f"cannot parse MJCF: {error}") from error
    worldbody = root.find("worldbody")
    actuators = root.find("actuator")
    if worldbody is None or actuators is None:
        raise ValueError("MJCF has no <worldbody> or no <actuator>")
    bodies = _bodies(worldbody)
    body_of_joint = {name: index for index, body in enumerate(bodies) for name, _ in body.joints if name}
    actuated = [element.get("joint") for element in actuators]
    if not actuated or any(name is None or name not in body_of_joint for name in actuated):
        raise ValueError("every actuator must drive a named joint of the model")
    joint_names = tuple(str(name) for name in actuated)

    roots: list[int] = []  # the top-level body of each body's tree (a parent comes before its children)
    for index, body in enumerate(bodies):
        roots.append(index if body.parent < 0 else roots[body.parent])
    root_body = roots[body_of_joint[joint_names[0]]]
    in_tree = [index for index in range(len(bodies)) if roots[index] == root_body]
    moved = [i for i in in_tree if i != root_body and any(kind in _MOVING_JOINT_TYPES for _, kind in bodies[i].joints)]
    nodes = [root_body, *moved]
    node_index = {body: position for position, body in enumerate(nodes)}

    def name_of(index: int) -> str:
        name = bodies[index].element.get("name")
        if name:
            return name
        if not bodies[index].joints:
            raise ValueError("an unnamed body without joints cannot be a node")
        return f"{bodies[index].joints[0][0]}_link"

    parents, children = [], []
    for joint in joint_names:
        child = body_of_joint[joint]
        ancestor = bodies[child].parent
        while ancestor not in node_index:
            if ancestor < 0:
                raise ValueError(f"joint {joint} has no ancestor node")
            ancestor = bodies[ancestor].parent
        parents.append(node_index[ancestor])
        children.append(node_index[child])
    all_names = {element.get("name", "") for element in worldbody.iter("body")}
    robot = robot_from_body_names(all_names)
    if robot not in ROBOTS:
        raise ValueError(f"MJCF is none of the known robots: {', '.join(ROBOTS)}")
    return RobotTopology(
        robot=robot,
        body_names=tuple(name_of(index) for index in nodes),
        joint_names=joint_names,
        joint_parent_nodes=tuple(parents),
        joint_child_nodes=tuple(children),
    )


@dataclass(frozen=True)
class Actuation:
    """What a controller needs of the MJCF besides the graph: control bounds and period."""

    action_low: tuple[float, ...]
    """[A] lower control bound of each actuator (actuator order)."""
    action_high: tuple[float, ...]
    """[A] upper control bound."""
    control_dt: float
    """Control period (s): frame_skip x the MJCF's physics timestep."""


def actuation_from_mjcf(xml: str) -> Actuation:
    """Control bounds (``ctrlrange`` of each actuator, else of the top-level ``<default>``) and the control
    period of the robot described by MJCF text; ValueError if an actuator has no control range."""
    topology = topology_from_mjcf(xml)  # also checks that the text parses
    root = ElementTree.fromstring(xml)
    defaults: dict[str, str] = {}
    top_default = root.find("default")
    if top_default is not None:
        for element in top_default:
            if element.get("ctrlrange"):
                defaults[element.tag] = str(element.get("ctrlrange"))
    lows, highs = [], []
    actuators = root.find("actuator")
    for element in actuators if actuators is not None else ():
        text = element.get("ctrlrange") or defaults.get(element.tag) or defaults.get("general")
        if text is None:
            raise ValueError(f"actuator of joint {element.get('joint')} has no ctrlrange")
        low, high = (float(value) for value in text.split())
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ValueError(f"actuator of joint {element.get('joint')} has ctrlrange {text!r}; need finite low < high")
        lows.append(low)
        highs.append(high)
    option = root.find("option")
    timestep = float(option.get("timestep", "0.002")) if option is not None else 0.002  # MuJoCo's default
    if not (math.isfinite(timestep) and timestep > 0):
        raise ValueError(f"MJCF timestep must be a finite positive number, got {timestep}")
    return Actuation(tuple(lows), tuple(highs), timestep * robot_spec(topology.robot).frame_skip)


@functools.cache
def robot_topology(robot: str) -> RobotTopology:
    """The graph of ``robot`` on flat ground (Gymnasium's unmodified asset); ValueError for an unknown robot.
    Cached: a topology is immutable, and controllers check every state against it."""
    from gn_robot.robots import base_mjcf

    return topology_from_mjcf(base_mjcf(robot))
