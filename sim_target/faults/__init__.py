"""Fault injection for the simulated rig: transducer, bus, valve and plant faults on a schedule.

A pure-ish block: explicit state, no wall clock, every random draw from a numpy Generator
seeded from the run's seed (one stream per fault), so two lockstep runs with the same config
and seed inject the same faults into the same frames.

A fault kind is one class (`base.Fault`, registered with `@register`): its pydantic fields are
the config schema, the README's config reference and the `--inject` form; its methods are the
hooks it acts through. The kinds: `sensors` (the transducers), `bus` (the frames), `hydraulics`
(the valve and the plant). `spec` derives FAULT_MODELS, FAULT_KINDS and the FaultSpec union
from the registry and checks faults against a rig; `inject` reads the `--inject` form; the
`injector` calls, per hook, the faults that override it. The SimTarget calls:

- `begin(t)` at each SYNC, after the plant has advanced to t: the faults that started or ended
  at this SYNC, as events for the log;
- `load(base)` once: the load wrapped with the `load_step` forces (exact in time inside RK4);
- `plant_params(t, base, x)` before each period and before sampling: the plant's parameters
  with `supply_loss` (Ps) and `end_stop_contact` (a stroke limit moved to the obstacle); the
  same object while nothing changes, so the target rebuilds its Plant only on a change;
- `plant_input(t, u_ma, x, params)` before each period: `stuck_spool` (the current and state
  that hold the spool where it stuck);
- `valve(t, twin)`: `valve_fault` (calls the amplifier twin's `inject_fault(code, reason)`);
- `sensor_value(name, t, value)` on the true value before the twin adds noise and quantises:
  `spike`, `noise_burst`;
- `sensor_frame(name, t, frame)` on the twin's encoded TPDO: `sensor_dropout`,
  `frozen_sensor`, `broken_wire`;
- `outgoing(t, frames, stamp)` on the target's answer to the SYNC at t, and `transmit(t,
  frame)` on a frame it sends at another moment (boot-up, heartbeat, EMCY): `corrupted_frame`,
  `frame_loss`, `frame_delay`, `bus_silence`.

Timing: a fault is active while at_s <= t < at_s + duration_s (to within 1 ns), evaluated at
the SYNC times t = k / rate_hz; plant faults act over the periods that start inside that
window (zero-order hold, as the valve current), a `load_step` at the RK4 substeps' own times.
"""

from sim_target.faults.base import EPS_S, SENSOR_NAMES, Fault, FaultState, register
from sim_target.faults.bus import (
    BusSilenceFault,
    CorruptedFrameFault,
    FrameDelayFault,
    FrameLossFault,
)
from sim_target.faults.hydraulics import (
    EndStopContactFault,
    LoadStepFault,
    StuckSpoolFault,
    SupplyLossFault,
    ValveFaultFault,
)
from sim_target.faults.inject import parse_inject
from sim_target.faults.injector import FaultInjector
from sim_target.faults.sensors import (
    BrokenWireFault,
    FrozenSensorFault,
    NoiseBurstFault,
    SensorDropoutFault,
    SpikeFault,
)
from sim_target.faults.spec import (
    FAULT_KINDS,
    FAULT_MODELS,
    FaultsConfig,
    FaultSpec,
    check_faults,
    parse_faults,
    validate_faults,
)

__all__ = [
    "EPS_S",
    "FAULT_KINDS",
    "FAULT_MODELS",
    "SENSOR_NAMES",
    "BrokenWireFault",
    "BusSilenceFault",
    "CorruptedFrameFault",
    "EndStopContactFault",
    "Fault",
    "FaultInjector",
    "FaultSpec",
    "FaultState",
    "FaultsConfig",
    "FrameDelayFault",
    "FrameLossFault",
    "FrozenSensorFault",
    "LoadStepFault",
    "NoiseBurstFault",
    "SensorDropoutFault",
    "SpikeFault",
    "StuckSpoolFault",
    "SupplyLossFault",
    "ValveFaultFault",
    "check_faults",
    "parse_faults",
    "parse_inject",
    "register",
    "validate_faults",
]
