"""The MuJoCo oracle (gn_mpc.oracle) against gn_sim's Simulator: predictions, faults, returns, control."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gn_mpc.oracle import OracleConfig, OracleModel
from gn_mpc.planners import make_planner, planner_config
from gn_sim.config import SimConfig
from gn_sim.simulator import Simulator

CRIPPLED = {"half_cheetah": "bthigh", "ant": "hip_2"}


def _warm_simulator(robot: str, seed: int, steps: int = 15, terrain: str = "flat") -> Simulator:
    sim = Simulator(SimConfig(robot=robot, seed=seed, terrain=terrain))
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        sim.step(rng.uniform(-1, 1, sim.topology.action_dim))
    return sim


def _one_step_error(sim: Simulator, oracle: OracleModel, action: np.ndarray) -> float:
    state, time = sim.last.state, sim.sim_time
    predicted = oracle.predict_next(torch.tensor(state)[None], torch.tensor(action)[None], time=time)[0].numpy()
    return float(np.abs(predicted - sim.step(action).state).max())


@pytest.mark.parametrize("robot", ["half_cheetah", "ant"])
def test_one_step_prediction_equals_the_simulator_healthy_and_crippled(robot: str) -> None:
    sim = _warm_simulator(robot, seed=11)
    with OracleModel(sim.mjcf) as oracle:
        rng = np.random.default_rng(0)
        healthy = [_one_step_error(sim, oracle, rng.uniform(-1, 1, sim.topology.action_dim)) for _ in range(3)]
        joint = CRIPPLED[robot]
        sim.cripple_joint(joint, 0.0)
        # The oracle has not heard of the fault yet: its prediction is wrong, which shows the fault matters ...
        stale = _one_step_error(sim, oracle, np.ones(sim.topology.action_dim))
        oracle.update_faults({joint: 0.0})
        crippled = [_one_step_error(sim, oracle, rng.uniform(-1, 1, sim.topology.action_dim)) for _ in range(3)]
        sim.cripple_joint(joint, 0.4)
        oracle.update_faults(sim.faults.joint_strengths)  # the same, as a list in actuator order
        crippled.append(_one_step_error(sim, oracle, rng.uniform(-1, 1, sim.topology.action_dim)))
    assert max(healthy) <= 1e-9
    assert stale > 1e-4
    assert max(crippled) <= 1e-9  # ... and once told, it predicts exactly again


@pytest.mark.parametrize("robot", ["half_cheetah", "ant"])
def test_perturbation_acts_for_its_remaining_time(robot: str) -> None:
    sim = _warm_simulator(robot, seed=12)
    with OracleModel(sim.mjcf) as oracle:
        body = sim.topology.body_names[1]
        sim.apply_perturbation(body, np.array([30.0, 0.0, 40.0]), np.array([0.0, 2.0, 0.0]), 0.07)  # 7 substeps
        faults = sim.faults
        oracle.update_faults(faults.joint_strengths, faults.perturbations, time=sim.sim_time)
        rng = np.random.default_rng(1)
        # Without the wrench the prediction is off: the test below would notice a missing perturbation.
        with OracleModel(sim.mjcf) as unaware:
            state, action = torch.tensor(sim.last.state)[None], torch.zeros(1, sim.topology.action_dim)
            difference = unaware.predict_next(state, action) - oracle.predict_next(state, action, sim.sim_time)
            assert difference.abs().max() > 1e-3
        # Steps 1 (5 substeps on), 2 (2 on, 3 off: expires mid-step), 3 (off): the countdown comes from `time`.
        errors = [_one_step_error(sim, oracle, rng.uniform(-1, 1, sim.topology.action_dim)) for _ in range(3)]
        assert max(errors) <= 1e-9
        # A wrench until cleared (negative duration) on the root.
        sim.apply_perturbation(sim.topology.body_names[0], np.array([0.0, 0.0, -20.0]), np.zeros(3), -1.0)
        oracle.update_faults(None, sim.faults.perturbations, time=sim.sim_time)
        assert _one_step_error(sim, oracle, np.zeros(sim.topology.action_dim)) <= 1e-9


def test_blocks_terrain_comes_with_the_mjcf() -> None:
    sim = Simulator(SimConfig(robot="half_cheetah", seed=3, terrain="blocks", terrain_seed=2))
    with OracleModel(sim.mjcf) as oracle:
        assert oracle.model.nbody > 100  # the blocks are in the oracle's world
        # From the reset state the blocks are at rest, as the oracle assumes: the prediction is exact.
        assert _one_step_error(sim, oracle, np.full(6, 0.5)) <= 1e-9


def test_returns_equal_the_simulator_rewards_along_a_sequence() -> None:
    sim = _warm_simulator("half_cheetah", seed=13)
    rng = np.random.default_rng(2)
    actions = rng.uniform(-1, 1, (4, 8, 6))
    with OracleModel(sim.mjcf, OracleConfig(threads=2, max_buffer_mb=0.01)) as oracle:  # tiny buffer: chunked
        returns = oracle.returns(sim.last.state, actions)
        objective = oracle.objective(sim.last.state)
        torch_returns = objective(torch.tensor(actions, dtype=torch.float32))
    # Execute candidate 2 in the simulator.
    rewards = [sim.step(action).reward for action in actions[2]]
    assert returns[2] == pytest.approx(sum(rewards), abs=1e-9)
    assert torch_returns.dtype == torch.float32
    assert torch.allclose(torch_returns, torch.tensor(returns, dtype=torch.float32), atol=1e-4)


def test_ant_returns_stop_at_termination() -> None:
    sim = Simulator(SimConfig(robot="ant", seed=4))
    state = sim.last.state.copy()
    state[2] = 1.6  # the torso starts above healthy_z_range (1.0): the first step is terminal
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, (3, 6, 8))
    with OracleModel(sim.mjcf) as oracle:
        long = oracle.returns(state, actions)
        first = oracle.returns(state, actions[:, :1])
    assert np.allclose(long, first, atol=1e-12)  # only the terminal step counts
    assert np.all(first < 0.5)  # and it carries no healthy bonus (a healthy step earns 1.0)


def test_bad_faults_are_refused_and_change_nothing() -> None:
    sim = Simulator(SimConfig(robot="half_cheetah"))
    with OracleModel(sim.mjcf) as oracle:
        gear = oracle.model.actuator_gear[:, 0].copy()
        with pytest.raises(ValueError, match="valid joints"):
            oracle.update_faults({"knee": 0.5})
        with pytest.raises(ValueError, match=r"\[0, 1\]"):
            oracle.update_faults({"bthigh": 1.5})
        with pytest.raises(ValueError, match="joint strengths for"):
            oracle.update_faults([1.0, 1.0])
        assert np.array_equal(oracle.model.actuator_gear[:, 0], gear)
        oracle.update_faults({"fshin": 0.5})
        assert oracle.model.actuator_gear[4, 0] == pytest.approx(0.5 * gear[4])
        oracle.clear_faults()
        assert np.array_equal(oracle.model.actuator_gear[:, 0], gear)
    with pytest.raises(ValueError):
        OracleModel("<mujoco><worldbody/></mujoco>")


def test_oracle_planned_half_cheetah_runs_faster_than_random_actions() -> None:
    steps = 25
    baseline = []
    for seed in range(3):  # random actions: the baseline, measured here
        sim = Simulator(SimConfig(robot="half_cheetah", seed=seed))
        rng = np.random.default_rng(seed)
        start = sim.last.state[0]
        for _ in range(steps):
            sim.step(rng.uniform(-1, 1, 6))
        baseline.append(sim.last.state[0] - start)
    sim = Simulator(SimConfig(robot="half_cheetah", seed=0))
    start = sim.last.state[0]
    with OracleModel(sim.mjcf) as oracle:
        physics = oracle.physics
        config = planner_config("cem", horizon=8, candidates=48, iterations=2)
        planner = make_planner("cem", config, physics.action_low, physics.action_high)
        for _ in range(steps):
            result = planner.plan(oracle.objective(sim.last.state))
            assert np.all(np.abs(result.action.numpy()) <= 1.0)
            sim.step(result.action.numpy())
    planned = sim.last.state[0] - start
    print(f"planned {planned:.2f} m, random {np.round(baseline, 2)} m")
    # Random actions barely move (|dx| ~ 0.1 m in 1.25 s); the planned run must beat the best of them clearly.
    assert planned > max(baseline) + 0.5, (planned, baseline)


_STRESS = """
import sys, threading, time
import numpy as np
from gn_mpc.oracle import OracleModel
from gn_sim.config import SimConfig
from gn_sim.simulator import Simulator

sim = Simulator(SimConfig())
texts = [sim.mjcf, Simulator(SimConfig(robot="ant")).mjcf]
state = np.asarray(sim.last.state)
planning = OracleModel(sim.mjcf)
stop = time.monotonic() + float(sys.argv[1])

def build() -> None:  # what mpc_node's executor thread does on every robot_description
    index = 0
    while time.monotonic() < stop:
        OracleModel(texts[index % 2]).close()
        index += 1

def plan() -> None:  # unstable rollouts: MuJoCo warns from the rollout pool's threads
    rng = np.random.default_rng(0)
    while time.monotonic() < stop:
        start = state + rng.normal(0.0, 1.0, state.shape) * rng.choice([1.0, 1e2, 1e4, 1e5])
        planning.returns(start, rng.uniform(-1.0, 1.0, (16, 3, 6)))

threads = [threading.Thread(target=build), threading.Thread(target=plan)]
for thread in threads:
    thread.start()
for thread in threads:
    thread.join()
planning.close()
print("survived")
"""


def test_compiling_worlds_while_unstable_rollouts_warn_does_not_abort(tmp_path) -> None:  # noqa: ANN001
    """Regression: the MuJoCo warning handler was swapped around every compile; a rollout thread that warned
    meanwhile aborted the process ("libc++abi: terminating"). That happened within 40 s in 3 of 3 runs of
    this script before the fix (the oracle's controller died so in the fuzz test about 1 run in 10)."""
    import subprocess
    import sys

    script = tmp_path / "stress.py"
    script.write_text(_STRESS)
    done = subprocess.run(
        [sys.executable, str(script), "20"], cwd=tmp_path, capture_output=True, text=True, timeout=180
    )
    assert done.returncode == 0 and "survived" in done.stdout, (done.returncode, done.stderr[-2000:])
    assert "more like it" in done.stderr  # the warning flood came through the filter, throttled
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()  # and not through MuJoCo's default handler


def test_the_warning_filter_stays_installed_and_throttles_repeats(capsys) -> None:  # noqa: ANN001
    import mujoco

    from gn_robot import physics

    physics.load_model(Simulator(SimConfig()).mjcf)
    handler = mujoco.get_mju_user_warning()
    assert handler is not None
    physics.load_model(Simulator(SimConfig(robot="ant")).mjcf)
    assert mujoco.get_mju_user_warning() is handler  # never swapped: rollout threads may be inside it
    capsys.readouterr()
    for dof in range(5):
        physics.filtered_warning(f"Nan, Inf or huge value in QACC at DOF {dof}. Time = 0.{dof}000.")
    physics.filtered_warning("settotalmass is deprecated")
    printed = capsys.readouterr().err.splitlines()
    assert len([line for line in printed if "QACC" in line]) <= 1 and not any("settotalmass" in p for p in printed)
