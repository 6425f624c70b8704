"""Plant, controllers and supervisor advanced together on one time grid. Pure numerics, no I/O.

The plant integrates at `dt_s`; every `control_period_s` (an integer number of steps) the supervisor,
the engine ECU and the transmission controller run once and set the plant's commands, and the true
torque constant and the grade are updated from their profiles. Time is the step count times `dt_s`.
With `on_step` set, the plant is integrated one step at a time and `on_step(sim)` sees every step's
state (a bench's period means); without it, a control period's steps are integrated in one call.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from firmware_py.topology import CONVENTIONAL, P2_HYBRID
from vcan_sim import ecus
from vcan_sim.plant import Plant
from vcan_sim.profiles import CProfile, GradeProfile


class Supervisor(Protocol):
    """What the simulation runs every control period and the buses read: the P2 hybrid's HCU
    (`vcan_sim.supervisor.HybridSupervisor`) or the conventional car's (`vcan_sim.lockup`)."""

    clutch_state_reported: int
    hybrid_mode: int
    clutch_capacity_cmd_nm: float

    def update(self, t_s: float, dt_s: float) -> None: ...


class Simulation:
    """One run of the driveline: `advance(n)` integrates n plant steps, running the controllers on time."""

    def __init__(
        self,
        plant: Plant,
        ems: ecus.EngineEcu,
        tcu: ecus.Tcu,
        supervisor: Supervisor,
        c_profile: CProfile,
        grade: GradeProfile,
        control_period_s: float = 0.01,
        name: str = "",
        duration_s: float = 0.0,
    ) -> None:
        steps = round(control_period_s / plant.dt_s)
        if steps < 1 or abs(steps * plant.dt_s - control_period_s) > 1e-9:
            raise ValueError("control_period_s must be a whole number of plant steps")
        self.plant = plant
        self.ems = ems
        self.tcu = tcu
        self.supervisor = supervisor
        self.c_profile = c_profile
        self.grade = grade
        self.name = name
        #: The scenario's run length, s (the end of C's drift).
        self.duration_s = duration_s
        self.dt_s = plant.dt_s
        self.control_period_s = control_period_s
        self.steps_per_control = steps
        self.step_index = 0
        self._to_control = 0
        plant.c_true = c_profile.at(0.0)
        plant.set_grade(grade.angle_rad(0.0))
        self._grade_varies = not grade.constant
        #: Called after every plant step with the simulation (None: not called).
        self.on_step: Callable[[Simulation], None] | None = None

    @property
    def topology(self) -> str:
        """The powertrain simulated (`firmware_py.topology`): conventional with a converter."""
        return CONVENTIONAL if self.plant.params.converter is not None else P2_HYBRID

    @property
    def t_s(self) -> float:
        """Simulated time, s."""
        return self.step_index * self.dt_s

    def _control(self) -> None:
        t = self.t_s
        dt = self.control_period_s
        plant = self.plant
        plant.c_true = self.c_profile.at(t)
        if self._grade_varies:
            plant.set_grade(self.grade.angle_rad(t))
        self.supervisor.update(t, dt)
        self.ems.update(dt, plant)
        self.tcu.update(dt, plant)

    def advance(self, n_steps: int) -> None:
        """Integrate `n_steps` plant steps, running the controllers at each control instant."""
        plant = self.plant
        while n_steps > 0:
            if self._to_control == 0:
                self._control()
                self._to_control = self.steps_per_control
            k = n_steps if n_steps < self._to_control else self._to_control
            observer = self.on_step
            if observer is None:
                plant.integrate(k)
                self.step_index += k
            else:
                for _ in range(k):
                    plant.integrate(1)
                    self.step_index += 1
                    observer(self)
            self._to_control -= k
            n_steps -= k

    def advance_to(self, t_s: float) -> None:
        """Integrate up to the step nearest `t_s` (s); nothing if that is not ahead."""
        target = round(t_s / self.dt_s)
        if target > self.step_index:
            self.advance(target - self.step_index)
