"""Scenarios: the paper's case, its two negative variants, and the standard drive cycles.

==============  =====  ======================================================================
name            s      what happens
==============  =====  ======================================================================
``paper``       60     3rd gear, gearbox clutch locked, 50 km/h held by the motor; the engine
                       starts, is synchronised by the slipping clutch and locked three times
                       (from 2, 21 and 40 s), about 12 s locked each, its torque varied
``ev-only``     60     as ``paper`` with the engine never started (clutch never locks)
``slip-only``   60     as ``paper`` with the engine running 300 rpm above the motor and the
                       clutch slipping under a varied capacity; it never locks
``wltc``        1800   WLTC class 3b from standstill, EV/engine strategy, shifts
``udds``        1369   US EPA UDDS
``us06``        600    US EPA US06
``hwfet``       765    US EPA HWFET
``lockup``      60     a conventional car (torque converter, lock-up clutch, no motor): 3rd
                       gear at 50 km/h held by the engine, the lock-up clutch released, then
                       engaged and locked three times (from 2, 21 and 40 s) for 11 s each with
                       the paper's excitation on the engine torque (`vcan_sim.lockup`)
==============  =====  ======================================================================

The drive cycles are the P2 hybrid's unless `ScenarioConfig.powertrain` is "conventional": then
the conventional car drives them with its automatic gearbox (`vcan_sim.automatic`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from firmware_py.topology import CONVENTIONAL, P2_HYBRID, TOPOLOGIES
from firmware_py.vehicle import VehicleParams
from vcan_sim import ecus, engine_map
from vcan_sim.automatic import AutomaticCycleSupervisor
from vcan_sim.cycles import CYCLE_FILES, load_cycle
from vcan_sim.lockup import LockupSupervisor
from vcan_sim.params import PlantParams, default_params
from vcan_sim.plant import Plant
from vcan_sim.profiles import CProfile, GradeProfile
from vcan_sim.simulation import Simulation, Supervisor
from vcan_sim.supervisor import CycleSupervisor, PaperSupervisor

PAPER_SPEED_M_S = 50.0 / 3.6
PAPER_GEAR = 3
PAPER_DURATION_S = 60.0

_PAPER_LIKE = {"paper": (True, False), "ev-only": (False, False), "slip-only": (True, True)}

#: The conventional car's scenario (`vcan_sim.lockup`).
LOCKUP = "lockup"
#: Every scenario name, in the order `--help` lists them.
SCENARIOS: tuple[str, ...] = (*_PAPER_LIKE, *CYCLE_FILES, LOCKUP)
#: Scenarios of a conventional powertrain (the others are the P2 hybrid's).
CONVENTIONAL_SCENARIOS = frozenset({LOCKUP})
#: `lockup`'s road: uphill, so that the engine torque stays positive through the excitation, as
#: in the paper's scenario; at zero torque the gearbox's mesh loss changes sign, a regime the
#: estimator's model treats with a hysteresis and the scenario does not set out to test, %.
LOCKUP_GRADE_PERCENT = 2.5


def conventional_vehicle() -> VehicleParams:
    """The conventional car the simulator plays: the reference vehicle's driveline behind a torque
    converter (the shipped dbc/torquecomp_conv.toml's [vehicle]; converter inertias assumed)."""
    return VehicleParams(topology=CONVENTIONAL, pump_inertia_kg_m2=0.08, turbine_inertia_kg_m2=0.04)


def default_grade(name: str) -> GradeProfile:
    """The road of scenario `name` unless a run names its own: level, but for `lockup`'s
    `LOCKUP_GRADE_PERCENT` uphill."""
    return GradeProfile(((0.0, LOCKUP_GRADE_PERCENT),)) if name == LOCKUP else GradeProfile()


def default_duration_s(name: str) -> float:
    """The natural length of scenario `name`, s; KeyError for an unknown name."""
    if name in _PAPER_LIKE or name == LOCKUP:
        return PAPER_DURATION_S
    return load_cycle(name).duration_s


@dataclass(frozen=True, slots=True)
class ScenarioConfig:
    """What a run is: the scenario and what the command line may change about it.

    Attributes:
        name: one of SCENARIOS.
        duration_s: run length, s (None: the scenario's own).
        c_true: the true torque constant, constant or drifting (None: 1.0). Its `duration_s` is the
            time its drift ends.
        grade: road grade profile (None: the scenario's own, level but for `lockup`'s
            `LOCKUP_GRADE_PERCENT`).
        payload_kg: mass added to the vehicle, kg.
        gearbox_efficiency: mesh efficiency used in every gear instead of the table (None: the table).
        powertrain: the car that drives it (`firmware_py.topology`): None, the scenario's own (the
            P2 hybrid, the conventional car for `lockup`); "conventional" drives a drive cycle with
            the automatic gearbox (`vcan_sim.automatic`).
    """

    name: str = "paper"
    duration_s: float | None = None
    c_true: CProfile | None = None
    grade: GradeProfile | None = None
    payload_kg: float = 0.0
    gearbox_efficiency: float | None = None
    powertrain: str | None = None

    def run_duration_s(self) -> float:
        """The run length, s."""
        return self.duration_s if self.duration_s is not None else default_duration_s(self.name)

    @property
    def topology(self) -> str:
        """The powertrain that drives the scenario (`powertrain`, or the scenario's own)."""
        if self.powertrain is not None:
            return self.powertrain
        return CONVENTIONAL if self.name in CONVENTIONAL_SCENARIOS else P2_HYBRID


def build_simulation(
    config: ScenarioConfig, params: PlantParams | None = None, dt_s: float = 0.001
) -> Simulation:
    """A ready-to-run Simulation of `config`; ValueError for an unknown scenario or bad values."""
    if config.name not in SCENARIOS:
        raise ValueError(f"unknown scenario {config.name!r} (choose from {', '.join(SCENARIOS)})")
    topology = config.topology
    if topology not in TOPOLOGIES:
        raise ValueError(f"unknown powertrain {topology!r} (choose from {', '.join(TOPOLOGIES)})")
    if topology == CONVENTIONAL and config.name in _PAPER_LIKE:
        raise ValueError(
            f"{config.name}: a P2 hybrid's scenario (a conventional car drives lockup or a drive cycle)"
        )
    if topology == P2_HYBRID and config.name == LOCKUP:
        raise ValueError("lockup: the conventional car's scenario (a P2 hybrid drives paper)")
    if params is not None:
        p = params
    else:
        p = PlantParams.from_nominal(conventional_vehicle()) if topology == CONVENTIONAL else default_params()
    if config.gearbox_efficiency is not None:
        p = replace(p, gear_efficiencies=(config.gearbox_efficiency,) * len(p.gear_ratios))
    duration = config.run_duration_s()
    grade = config.grade if config.grade is not None else default_grade(config.name)
    c_profile = config.c_true if config.c_true is not None else CProfile(1.0, 1.0, duration)
    plant = Plant(p, dt_s, config.payload_kg)
    ems = ecus.EngineEcu(p)
    supervisor: Supervisor
    if config.name == LOCKUP:
        if p.converter is None:
            raise ValueError("lockup: the plant has no torque converter (a conventional car's parameters)")
        plant.set_grade(grade.angle_rad(0.0))
        tcu = ecus.Tcu(p, PAPER_GEAR)
        _locked_cruise(plant, PAPER_SPEED_M_S)

        def lockup_reference(t_s: float) -> tuple[float, float]:
            return PAPER_SPEED_M_S, 0.0

        lockup = LockupSupervisor(plant, ems, tcu, lockup_reference)
        lockup.driver.preload(
            plant.engine_torque_nominal_nm() * p.final_drive_ratio * plant.gear_ratio, PAPER_SPEED_M_S
        )
        supervisor = lockup
    elif config.name in _PAPER_LIKE:
        engagements, hold_slip = _PAPER_LIKE[config.name]
        plant.set_grade(grade.angle_rad(0.0))
        plant.set_steady_cruise(PAPER_SPEED_M_S, PAPER_GEAR)
        tcu = ecus.Tcu(p, PAPER_GEAR)

        def paper_reference(t_s: float) -> tuple[float, float]:
            return PAPER_SPEED_M_S, 0.0

        supervisor = PaperSupervisor(plant, ems, tcu, paper_reference, engagements, hold_slip)
        # start the driver's integrator at the steady-state wheel torque
        supervisor.driver.preload(
            plant.motor_torque_nm * p.final_drive_ratio * plant.gear_ratio, PAPER_SPEED_M_S
        )
    else:
        cycle = load_cycle(config.name)
        plant.set_gear(1)
        plant.gearbox_clutch_capacity_cmd_nm = p.gearbox_clutch_capacity_max_nm
        plant.gearbox_clutch_capacity_nm = p.gearbox_clutch_capacity_max_nm
        plant.gearbox_clutch_locked = True
        tcu = ecus.Tcu(p, 1)
        if topology == CONVENTIONAL:
            if p.converter is None:
                raise ValueError(
                    f"{config.name}: the plant has no torque converter (a conventional car's parameters)"
                )
            # the engine idling, the car held by the brakes: the converter creeps against them
            plant.engine_speed_rad_s = plant.disc_speed_rad_s = p.engine.idle_speed_rad_s
            plant.fuel_on = True
            supervisor = AutomaticCycleSupervisor(plant, ems, tcu, cycle.reference)
        else:
            supervisor = CycleSupervisor(plant, ems, tcu, cycle.reference)
    return Simulation(plant, ems, tcu, supervisor, c_profile, grade, name=config.name, duration_s=duration)


def _locked_cruise(plant: Plant, speed_m_s: float) -> None:
    """Steady cruise of a conventional car with the lock-up clutch locked: the engine turns with the
    turbine and delivers (at C = 1) what holds the speed; no motor torque."""
    p = plant.params
    plant.set_steady_cruise(speed_m_s, PAPER_GEAR)
    t_in = plant.motor_torque_nm  # what the gearbox input needs
    plant.motor_torque_nm = plant.motor_torque_cmd_nm = 0.0
    w = plant.motor_speed_rad_s
    plant.engine_speed_rad_s = plant.disc_speed_rad_s = w
    plant.engine_clutch_capacity_nm = plant.engine_clutch_capacity_cmd_nm = p.engine_clutch_capacity_max_nm
    plant.engine_clutch_locked = True
    plant.damper_twist_rad = t_in / p.damper_stiffness_nm_per_rad
    plant.fuel_on = True
    plant.demand = plant.demand_cmd = engine_map.demand_for_net_nm(p.engine, t_in, w, 0.0)
