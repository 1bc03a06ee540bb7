r"""The emulated vehicle: the simulator's longitudinal dynamics for one free-flowing car.

The same chain as the simulator's (:func:`rfbump.sim.kernels.post_tick`),
without a leader:

.. math::
    a_{IDM} = a_{max}\,(1 - (v/v_0)^\delta), \quad
    a_{cmd} = \mathrm{clip}\big(\min(a_{IDM}, (L - v)/\tau_{lim}),\,
              -b_{max},\, \max(a_{avail}, 0)\big)

with :math:`L` the limiter's limit, :math:`\tau_{lim}` the scenario's
``limiter_tau_s``, :math:`b_{max} = \min(\text{max\_decel}, \mu g)` and
:math:`a_{avail}` the power-limited traction less drag and rolling
resistance; a first-order actuator :math:`a \leftarrow a + (a_{cmd} - a)\alpha`,
:math:`\alpha = 1 - e^{-h/t_{lag}}`; :math:`v' = \max(0, v + a h)` and the
trapezoidal :math:`x' = x + (v + v') h / 2`. The rig steps it at a finer
``h`` than the scenario's ``dt_s`` so that a command acts within a few tens
of milliseconds of its arrival, as on a vehicle's bus.
"""

from __future__ import annotations

import math

from rfbump import paper
from rfbump.physics.idm import IdmParams
from rfbump.physics.vehicle import VehicleClass

AIR_DENSITY_KGPM3 = 1.225


class Vehicle:
    """One vehicle's state and its step (see the module docstring).

    Parameters
    ----------
    cls
        The vehicle's class.
    x_m, desired_mps
        Start position [m] and the driver's desired speed [m/s] (also its start speed).
    friction
        Road friction :math:`\\mu`.
    limiter_tau_s
        The limiter's time constant [s].
    idm
        The car-following model (its exponent :math:`\\delta`).
    odometer_scale
        The wheel odometer's scale :math:`1 + \\delta` (the simulator's
        :func:`rfbump.sim.sensors.odometer_scale`): it reads ``scale`` times
        the distance travelled.
    """

    def __init__(
        self,
        cls: VehicleClass,
        x_m: float,
        desired_mps: float,
        friction: float,
        limiter_tau_s: float,
        idm: IdmParams,
        odometer_scale: float = 1.0,
    ) -> None:
        self.cls = cls
        self.x_m = x_m
        self.v_mps = desired_mps
        self.a_mps2 = 0.0
        self.desired_mps = desired_mps
        self.odometer_m = 0.0
        self.brake_mps2 = min(cls.max_decel_mps2, friction * paper.G_MPS2)
        self.tau_s = limiter_tau_s
        self.delta = idm.delta
        self.odometer_scale = odometer_scale

    def step(self, limit_mps: float, h_s: float) -> None:
        """Move on by ``h_s`` [s] under the limiter's limit ``limit_mps`` [m/s]."""
        c = self.cls
        v = self.v_mps
        a_idm = c.max_accel_mps2 * (1.0 - (v / max(self.desired_mps, 0.1)) ** self.delta)
        demand = min(a_idm, (limit_mps - v) / self.tau_s)
        traction = min(c.max_accel_mps2, c.power_kw * 1e3 / (c.mass_kg * max(v, 1.0)))
        resist = (
            0.5 * AIR_DENSITY_KGPM3 * c.drag_area_m2 * v * v / c.mass_kg
            + c.rolling_resistance * paper.G_MPS2
        )
        cmd = min(max(demand, -self.brake_mps2), max(traction - resist, 0.0))
        lag = c.actuator_lag_s
        alpha = -math.expm1(-h_s / lag) if lag > 0 else 1.0
        a = max(self.a_mps2 + (cmd - self.a_mps2) * alpha, -self.brake_mps2)
        v_new = max(v + a * h_s, 0.0)
        self.a_mps2 = (v_new - v) / h_s
        dx = 0.5 * (v + v_new) * h_s
        self.x_m += dx
        self.odometer_m += dx * self.odometer_scale
        self.v_mps = v_new


__all__ = ["Vehicle"]
