"""PI with velocity feedforward, the dissertation's baseline (4.36)."""

from __future__ import annotations

from pydantic import Field

from drivers.schema import Strict
from ehs_bench.controllers.base import Command, ControlContext, Controller, Measurement
from ehs_bench.references import RefSample


class PIFFGains(Strict):
    kp: float = Field(default=1500.0, description="proportional gain [mA/m]")
    ki: float = Field(default=200.0, description="integral gain [mA/(m s)]")
    kff: float = Field(default=100.0, description="velocity feedforward [mA/(m/s)]")
    anti_windup: bool = Field(
        default=True, description="stop integrating while the output saturates outward"
    )


class PIFF(Controller[PIFFGains]):
    """u = kp e + ki int(e) + kff xd' with e = xd - x1 (4.36).

    Anti-windup by conditional integration: the integral does not grow while the unsaturated
    output is beyond the current limit and the error would push it further out.
    """

    name = "pi_ff"
    summary = "PI with velocity feedforward (baseline)"
    equations = "(4.36); chapter 3 prints kp=1500, ki=20, kff=100"
    Gains = PIFFGains
    needs = ("position_m",)
    internal_names = ("e", "integral", "u_p", "u_i", "u_ff")

    def __init__(self, gains: PIFFGains, ctx: ControlContext) -> None:
        super().__init__(gains, ctx)
        # the (frozen) gains and context as plain attributes: step reads them every cycle,
        # and a pydantic model's attribute costs several times a plain one
        self._kp, self._ki, self._kff = gains.kp, gains.ki, gains.kff
        self._anti_windup = gains.anti_windup
        self._dt, self._limit = ctx.dt_s, ctx.current_limit_ma

    def reset(self) -> None:
        self.integral = 0.0  # int(e) dt [m s]

    def step(self, t: float, meas: Measurement, ref: RefSample) -> Command:
        kp, ki = self._kp, self._ki
        e = ref.x - meas.position_m  # (4.36) e = xd1 - x1
        integral = self.integral + e * self._dt  # backward rectangle: includes this e
        u_p, u_ff = kp * e, self._kff * ref.v
        u_i = ki * integral
        u = u_p + u_i + u_ff
        limit = self._limit
        if self._anti_windup and (u > limit and e > 0 or u < -limit and e < 0):
            integral = self.integral  # hold: integrating would only deepen the saturation
            u_i = ki * integral
            u = u_p + u_i + u_ff
        self.integral = integral
        return Command(u, (e, integral, u_p, u_i, u_ff))
