"""Device twins: the simulated ends of the drivers, built from the same device config."""

from __future__ import annotations

import can
import numpy as np

from drivers.config import SensorConfig, ValveConfig
from drivers.protocol import (
    CW_ACTIVE,
    SENSOR_PDO,
    SensorStatus,
    decode_setpoint,
    encode_valve_status,
    next_counter,
)
from drivers.scaling import CurrentScale, LinearScale

_NOISE_BLOCK = 4096


class NoiseSource:
    """White noise samples drawn in blocks (one numpy call per 4096 samples, not per frame)."""

    def __init__(self, level: float, distribution: str, rng: np.random.Generator) -> None:
        self.level = level
        self.uniform = distribution == "uniform"
        self._rng = rng
        self._block: list[float] = []
        self._i = 0

    def __call__(self) -> float:
        if self.level == 0.0:
            return 0.0
        if self._i >= len(self._block):
            raw = (
                self._rng.uniform(-1.0, 1.0, _NOISE_BLOCK)
                if self.uniform
                else self._rng.standard_normal(_NOISE_BLOCK)
            )
            self._block = (self.level * raw).tolist()
            self._i = 0
        n = self._block[self._i]
        self._i += 1
        return n


class SensorTwin:
    """A transducer: samples a true SI value, adds Gaussian noise, quantises to ADC counts."""

    def __init__(self, name: str, cfg: SensorConfig, noise: NoiseSource) -> None:
        self.name = name
        self.cob_id = cfg.tpdo_cob_id
        self.scale = LinearScale(cfg.range_min, cfg.range_max, cfg.bits)
        self._next_noise = noise
        self.counter = 0xFF  # the first frame carries counter 0

    def measure(self, value: float) -> tuple[int, int]:
        """(raw counts, status byte) for a true value."""
        value += self._next_noise()
        if value != value:  # NaN: a transducer reports a fault, it does not crash
            return 0, int(SensorStatus.FAULT)
        raw, clip = self.scale.to_raw(value)
        status = (
            0 if clip == 0 else SensorStatus.OVER_RANGE if clip > 0 else SensorStatus.UNDER_RANGE
        )
        return raw, int(status)

    def frame(self, value: float, stamp: float) -> can.Message:
        raw, status = self.measure(value)
        self.counter = next_counter(self.counter)
        return can.Message(
            timestamp=stamp,
            arbitration_id=self.cob_id,
            data=SENSOR_PDO.pack(raw, status, self.counter),
            is_extended_id=False,
        )


class ValveAmplifierTwin:
    """The amplifier: honours the current setpoint only when commanded ACTIVE (CiA 408 style)."""

    def __init__(self, cfg: ValveConfig, noise: NoiseSource | None = None) -> None:
        self._noise = noise
        self.rpdo_cob_id = cfg.rpdo_cob_id
        self.cob_id = cfg.tpdo_cob_id
        self.scale = CurrentScale(cfg.rated_current_ma)
        self.control_word = 0
        self.setpoint_raw = 0
        self.current_ma = 0.0  # what drives the torque motor
        self.counter = 0xFF
        self.malformed = 0

    def on_setpoint(self, data: bytes | bytearray) -> None:
        decoded = decode_setpoint(data)
        if decoded is None:
            self.malformed += 1
            return
        self.control_word, self.setpoint_raw = decoded
        # HOLD holds the null current and DISABLED switches the output off: both give 0 mA here.
        active = self.control_word & int(CW_ACTIVE) == CW_ACTIVE
        self.current_ma = self.scale.to_ma(self.setpoint_raw) if active else 0.0
        if active and self._noise is not None:
            self.current_ma += self._noise()  # input noise on the torque-motor current

    def status_frame(self, stamp: float) -> can.Message:
        self.counter = next_counter(self.counter)
        status_word = self.control_word & 0x0F
        return can.Message(
            timestamp=stamp,
            arbitration_id=self.cob_id,
            data=encode_valve_status(status_word, self.scale.to_raw(self.current_ma), self.counter),
            is_extended_id=False,
        )
