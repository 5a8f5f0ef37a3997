"""Terrains as MJCF edits: ``flat`` (Gymnasium's floor, untouched) and ``blocks``.

``blocks`` follows the half-cheetah "pier"/blocks task of Nagabandi et al. 2019: the floor along
the run is a row of blocks that yield under the feet. Each block sits on a vertical slide joint
with a restoring spring and a damping drawn from the terrain seed, so that stepping on different
blocks gives different contact dynamics. Spring and damping scale with the robot's mass, so the
ant (0.9 kg) and the half-cheetah (14 kg) sink alike.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import mujoco
import numpy as np

from gn_robot.faults import TERRAINS
from gn_robot.physics import install_warning_filter, load_model

GRAVITY = 9.81


@dataclass(frozen=True)
class BlocksConfig:
    """Geometry and dynamics of the ``blocks`` terrain."""

    count: int = 120
    """Number of blocks along +x."""
    length: float = 1.0
    """Block length along x (m)."""
    gap: float = 0.01
    """Gap between neighbouring blocks (m), so that blocks never touch each other."""
    width: float = 4.0
    """Block width along y (m)."""
    thickness: float = 0.1
    """Block thickness (m); the top surface rests at z = 0 like the flat floor."""
    start_x: float = -5.0
    """x of the rear edge of the first block (m)."""
    sink_under_weight: float = 0.05
    """Static sink (m) of one block carrying the robot's full weight (sets the spring)."""
    damping_per_kg: tuple[float, float] = (5.0, 60.0)
    """Range of damping / robot mass (N s/m/kg) drawn per block from the seed."""
    travel: tuple[float, float] = (-0.15, 0.05)
    """Slide range of a block around its rest height (m)."""
    mass_fraction: float = 0.2
    """Block mass as a fraction of the robot mass (gravity-compensated)."""
    floor_height: float = -1.0
    """The original floor is moved down here, out of reach."""


def world_mjcf(base_xml: str, terrain: str, seed: int, blocks: BlocksConfig | None = None) -> str:
    """MJCF text of the robot on ``terrain``. ``flat`` returns ``base_xml`` unchanged."""
    if terrain not in TERRAINS:
        raise ValueError(f"unknown terrain {terrain!r}; valid terrains: {', '.join(TERRAINS)}")
    if terrain == "flat":
        return base_xml
    blocks = blocks or BlocksConfig()
    # Round trip once so that compiler-time mass scaling (settotalmass) is baked into explicit
    # inertials and does not rescale the robot when the blocks' masses are added.
    robot_mass = float(np.sum(load_model(base_xml).body_mass))
    with _quiet_mujoco():
        baked = mujoco.MjSpec.from_string(base_xml)
        baked.compile()
        spec = mujoco.MjSpec.from_string(baked.to_xml())
    for geom in spec.worldbody.geoms:
        if geom.type == mujoco.mjtGeom.mjGEOM_PLANE:
            geom.pos = [geom.pos[0], geom.pos[1], blocks.floor_height]
    rng = np.random.default_rng(seed)
    stiffness = robot_mass * GRAVITY / blocks.sink_under_weight
    for index in range(blocks.count):
        center_x = blocks.start_x + (index + 0.5) * (blocks.length + blocks.gap)
        body = spec.worldbody.add_body(
            name=f"block_{index}", pos=[center_x, 0.0, -0.5 * blocks.thickness], gravcomp=1.0
        )
        body.add_joint(
            name=f"block_{index}_slide",
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[0.0, 0.0, 1.0],
            stiffness=stiffness,
            damping=robot_mass * float(rng.uniform(*blocks.damping_per_kg)),
            range=list(blocks.travel),
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        )
        body.add_geom(
            name=f"block_{index}_geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.5 * blocks.length, 0.5 * blocks.width, 0.5 * blocks.thickness],
            mass=blocks.mass_fraction * robot_mass,
            # Collides with the robot (contype 1) but never with the floor or other blocks.
            contype=0,
            conaffinity=1,
            rgba=[0.3 + 0.4 * (index % 2), 0.4, 0.6, 1.0],
        )
    spec.compile()
    return spec.to_xml()


def block_dampings(model: mujoco.MjModel) -> np.ndarray:
    """Damping (N s/m) of every block slide joint in a compiled world; empty on ``flat``."""
    joints = [j for j in range(model.njnt) if model.joint(j).name.startswith("block_")]
    return model.dof_damping[[model.jnt_dofadr[j] for j in joints]].copy()


@contextmanager
def _quiet_mujoco() -> Iterator[None]:
    """MjSpec's own ``settotalmass`` deprecation (a Python warning) silenced; MuJoCo's through the filter."""
    install_warning_filter()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*settotalmass.*")
        yield
