"""The gn-adapt stack on a full ROS 2 Jazzy install: ``ros2 launch gn_mpc stack.launch.py [arg:=value ...]``.

Starts ``gn_sim/sim_node``, ``gn_model/model_node`` and ``gn_mpc/mpc_node`` (``start_sim``,
``start_model``, ``start_mpc``: true/false) with their package parameter files (``share/<pkg>/config/<alias>.yaml`` or
``<pkg>.yaml``, else the only ``*.yaml``), then an optional extra params file, then the
arguments given here. Optionally records the contract's topics with ``ros2 bag record`` (MCAP).

    ros2 launch gn_mpc stack.launch.py robot:=ant planner:=mppi
    ros2 launch gn_mpc stack.launch.py start_mpc:=false params_file:=my_params.yaml
    ros2 launch gn_mpc stack.launch.py model:=oracle planner:=cem
    ros2 launch gn_mpc stack.launch.py record:=true bag:=runs/bag_ant

Fault schedules and the analysis are plain-Python tools of the repo (``scripts/fault --schedule
FILE``, ``scripts/analyze BAG``); they work against this launch as well. Where ``ros2 launch`` is
not available, ``scripts/launch`` does the same with the installed executables.
"""

from __future__ import annotations

import os
from pathlib import Path

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.launch_context import LaunchContext
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

NODES = (
    # (package, executable, node name, alias)
    ("gn_sim", "sim_node", "gn_sim", "sim"),
    ("gn_model", "model_node", "gn_model", "model"),
    ("gn_mpc", "mpc_node", "gn_mpc", "mpc"),
)
TOPICS = (
    "gn_sim/state",
    "gn_sim/robot_description",
    "gn_sim/faults",
    "joint_states",
    "clock",
    "gn_mpc/action",
    "gn_model/weights",
    "diagnostics",
)
# Launch argument -> (node it goes to, parameter name). Empty (the default) leaves the parameter alone.
PARAMETER_ARGUMENTS = {
    "robot": ("gn_sim", "robot"),
    "mode": ("gn_sim", "mode"),
    "episode_steps": ("gn_sim", "episode_steps"),
    "architecture": ("gn_model", "architecture"),
    "data_dir": ("gn_model", "data_dir"),
    "planner": ("gn_mpc", "planner"),
    "model": ("gn_mpc", "model"),
    "horizon": ("gn_mpc", "horizon"),
}


def default_params_files(package: str, alias: str, node_name: str) -> list[str]:
    """The package's own parameter file(s), by the same rule as scripts/launch."""
    try:
        config = Path(get_package_share_directory(package)) / "config"
    except PackageNotFoundError:
        return []
    files = sorted(config.glob("*.yaml")) if config.is_dir() else []
    named = [f for f in files if f.stem in (alias, package, node_name)]
    return [str(f) for f in (named or (files if len(files) == 1 else []))]


def _value(text: str) -> object:
    """A launch argument as a typed parameter value (``3`` -> int, ``true`` -> bool, ``ant`` -> str)."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def _launch_setup(context: LaunchContext) -> list:
    def arg(name: str) -> str:
        return LaunchConfiguration(name).perform(context).strip()

    extra = arg("params_file")
    if extra and not os.path.isfile(extra):
        raise RuntimeError(f"params_file {extra!r} does not exist")
    seed = arg("seed")
    actions: list = []
    for package, executable, node_name, alias in NODES:
        if arg(f"start_{alias}").lower() not in ("true", "1", "yes"):
            continue
        overrides = {
            param: _value(arg(name))
            for name, (node, param) in PARAMETER_ARGUMENTS.items()
            if node == node_name and arg(name)
        }
        if seed:
            overrides["seed"] = _value(seed)
        parameters: list = [*default_params_files(package, alias, node_name), *([extra] if extra else [])]
        if overrides:
            parameters.append(overrides)
        actions.append(
            Node(
                package=package,
                executable=executable,
                name=node_name,
                namespace=arg("namespace") or None,
                parameters=parameters,
                output="screen",
                emulate_tty=True,
            )
        )
    if arg("record").lower() in ("true", "1", "yes"):
        command = ["ros2", "bag", "record", "--storage", "mcap", *TOPICS]
        if arg("bag"):
            command += ["--output", arg("bag")]
        actions.append(ExecuteProcess(cmd=command, output="screen"))
    return actions


def generate_launch_description() -> LaunchDescription:
    arguments = [
        DeclareLaunchArgument("start_sim", default_value="true", description="start gn_sim/sim_node"),
        DeclareLaunchArgument("start_model", default_value="true", description="start gn_model/model_node"),
        DeclareLaunchArgument("start_mpc", default_value="true", description="start gn_mpc/mpc_node"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of every node"),
        DeclareLaunchArgument(
            "params_file",
            default_value="",
            description="extra ROS params file for every node (after the package defaults)",
        ),
        DeclareLaunchArgument("seed", default_value="", description="seed of every node (empty: the defaults)"),
        DeclareLaunchArgument("record", default_value="false", description="record the contract's topics"),
        DeclareLaunchArgument("bag", default_value="", description="bag directory for record:=true"),
    ]
    for name, (node, param) in PARAMETER_ARGUMENTS.items():
        arguments.append(DeclareLaunchArgument(name, default_value="", description=f"{node} parameter {param}"))
    return LaunchDescription([*arguments, OpaqueFunction(function=_launch_setup)])
