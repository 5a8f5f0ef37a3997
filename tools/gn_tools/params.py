"""ROS 2 parameter files and ``name:=value`` overrides, ROS-free.

A ROS params file maps node names (or patterns: ``/**``, ``/ns/node``, ``*``) to
``ros__parameters``. :func:`params_for_node` extracts what applies to one node, flattened to
dotted names (nested maps are nested parameter names); :func:`write_params_file` writes one
node's merged parameters back under ``/**`` (it is the only node in its process, and ``/**``
still applies after a namespace or node-name remap).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from gn_tools.contract import NODES, node_key


class ParamsError(ValueError):
    """A parameter file or override that cannot be used; the message names the problem."""


def load_yaml(path: Path) -> Any:
    """Parse a YAML file; errors name the file and the line."""
    try:
        text = Path(path).read_text()
    except OSError as error:
        raise ParamsError(f"cannot read {path}: {error.strerror or error}") from error
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ParamsError(f"{path}: invalid YAML: {error}") from error


def flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{'a': {'b': 1}}`` -> ``{'a.b': 1}``."""
    flat: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{'a.b': 1}`` -> ``{'a': {'b': 1}}`` (the nested form every ROS version parses)."""
    nested: dict[str, Any] = {}
    for name, value in flat.items():
        parts = name.split(".")
        target = nested
        for part in parts[:-1]:
            target = target.setdefault(part, {})
            if not isinstance(target, dict):
                raise ParamsError(f"parameter {name!r} clashes with parameter {part!r}")
        target[parts[-1]] = value
    return nested


def _matches(pattern: str, node_name: str, namespace: str) -> bool:
    """rcl's rule: the key is the node's fully qualified name, with ``*`` one token and ``**`` any."""
    full = (namespace.rstrip("/") + "/" + node_name) if namespace not in ("", "/") else "/" + node_name
    if not pattern.startswith("/"):
        pattern = "/" + pattern
    regex = "".join(
        ".*" if token == "**" else "[^/]*" if token == "*" else re.escape(token)
        for token in re.split(r"(\*\*|\*)", pattern)
    )
    return re.fullmatch(regex, full) is not None


def params_for_node(data: Any, node_name: str, namespace: str = "/", source: str = "params") -> dict[str, Any]:
    """The flattened parameters that a ROS params file (parsed ``data``) gives to ``node_name``."""
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ParamsError(f"{source}: a ROS params file must map node names to 'ros__parameters'")
    params: dict[str, Any] = {}
    for pattern, entry in data.items():
        if not isinstance(entry, Mapping) or "ros__parameters" not in entry:
            raise ParamsError(f"{source}: entry {pattern!r} has no 'ros__parameters' mapping")
        if not _matches(str(pattern), node_name, namespace):
            continue
        values = entry["ros__parameters"] or {}
        if not isinstance(values, Mapping):
            raise ParamsError(f"{source}: {pattern!r}.ros__parameters must be a mapping")
        params.update(flatten(values))
    return params


def write_params_file(path: Path, params: Mapping[str, Any]) -> Path:
    """Write ``params`` (flat or nested) as a ROS params file applying to every node (``/**``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    body = {"/**": {"ros__parameters": unflatten(flatten(params))}}
    path.write_text(yaml.safe_dump(body, sort_keys=False, default_flow_style=False))
    return path


def parse_value(text: str) -> Any:
    """A command-line value as ROS would read it: YAML scalars and lists (``3``, ``0.5``, ``true``, ``[1, 2]``)."""
    try:
        value = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        return text
    if isinstance(value, float) and not math.isfinite(value):
        return value
    if isinstance(value, (Mapping,)) or value is None:
        return text  # a mapping is no parameter value; keep the text (e.g. 'a: b')
    return value


@dataclass(frozen=True)
class Override:
    """One ``[NODE.]name:=value`` from the command line."""

    node: str | None
    """Node name (``gn_sim``...) or None: every started node that has the parameter."""
    name: str
    """Parameter name (dotted for nested)."""
    value: Any
    """Parsed value (:func:`parse_value`)."""


def parse_override(text: str) -> Override:
    """Parse ``name:=value`` or ``NODE.name:=value`` (NODE: gn_sim/sim, gn_model/model, gn_mpc/mpc)."""
    if ":=" not in text:
        raise ParamsError(f"override {text!r} is not of the form [NODE.]name:=value")
    target, value = text.split(":=", 1)
    target = target.strip()
    if not target:
        raise ParamsError(f"override {text!r} has no parameter name")
    node: str | None = None
    head, dot, rest = target.partition(".")
    if dot and rest:
        try:
            node = node_key(head)
            target = rest
        except ValueError:
            node = None  # a nested parameter name such as 'a.b'
    return Override(node=node, name=target, value=parse_value(value))


def apply_overrides(params: Mapping[str, Mapping[str, Any]], overrides: list[Override]) -> dict[str, dict[str, Any]]:
    """Apply overrides to per-node flat parameters (only the nodes in ``params`` are started).

    A bare ``name:=value`` sets ``name`` in every started node whose parameters already have it;
    it is an error when none has it (qualify it: ``NODE.name:=value``).
    """
    result = {node: dict(values) for node, values in params.items()}
    for override in overrides:
        if override.node is not None:
            if override.node not in result:
                started = ", ".join(result) or "none"
                raise ParamsError(
                    f"override {override.node}.{override.name} names a node that is not started (started: {started})"
                )
            result[override.node][override.name] = override.value
            continue
        targets = [node for node, values in result.items() if override.name in values]
        if not targets:
            known = "; ".join(f"{node}: {', '.join(sorted(values)) or '-'}" for node, values in result.items())
            aliases = "/".join(info.alias for info in NODES.values())
            raise ParamsError(
                f"parameter {override.name!r} is in no started node's parameters ({known}); "
                f"qualify it as NODE.{override.name}:=VALUE (NODE: {aliases} or the node name)"
            )
        for node in targets:
            result[node][override.name] = override.value
    return result
