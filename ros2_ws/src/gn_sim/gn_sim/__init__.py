"""gn_sim: MuJoCo half-cheetah and ant with fault injection (ROS-free core + one node module).

Core modules (no rclpy): :mod:`gn_sim.robots`, :mod:`gn_sim.layout`, :mod:`gn_sim.terrain`,
:mod:`gn_sim.simulator`, :mod:`gn_sim.config`. The ROS node lives in :mod:`gn_sim.node`.
"""

CORE_MODULES = ("gn_sim.robots", "gn_sim.layout", "gn_sim.terrain", "gn_sim.simulator", "gn_sim.config")
