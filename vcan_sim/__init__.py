"""vcan_sim: the P2-hybrid driveline plant that plays the ECUs of the torquecomp bus contract.

Pure numerics (no I/O, no clock): `params`, `engine_map`, `plant`, `ecus`, `driver`, `supervisor`,
`simulation`, `scenarios`, `profiles`. The bench's ideal sensor tier and the truth: `ideal`. The bus
boundary: `frames` (DBC packing), `stream` (ECU timing, noise, faults), `faults` (the grammar),
`candump` (log lines). Runners: `offline`, `live`; the command line: `cli` (`vcan-sim`).

A bench runs, for example::

    sim = build_simulation(ScenarioConfig("paper", c_true=CProfile(0.77, 0.77, 60.0)))
    m, truth = Measurement(), Truth()
    while sim.t_s < 60.0:
        sim.advance(10)              # 10 ms at the 1 ms plant step
        fill_measurement(sim, m)     # ideal sensors
        fill_truth(sim, truth)       # true T_o, T_e_net, C, clutch state
"""

from vcan_sim.ideal import Truth, fill_measurement, fill_truth
from vcan_sim.profiles import CProfile, GradeProfile
from vcan_sim.scenarios import SCENARIOS, ScenarioConfig, build_simulation
from vcan_sim.simulation import Simulation

__all__ = [
    "SCENARIOS",
    "CProfile",
    "GradeProfile",
    "ScenarioConfig",
    "Simulation",
    "Truth",
    "build_simulation",
    "fill_measurement",
    "fill_truth",
]
