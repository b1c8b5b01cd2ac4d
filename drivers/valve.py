"""Client of the servo-valve amplifier: current setpoint out, status and actual current in."""

from __future__ import annotations

import can

from drivers.config import ValveConfig
from drivers.pdo import Emcy, TpdoClient
from drivers.protocol import (
    EMCY_NO_ERROR,
    FAULT_STATES,
    STATUS_FAULT,
    STATUS_STATE_MASK,
    STATUS_STATE_SHIFT,
    VALVE_SETPOINT_PDO,
    VALVE_STATE_BY_CODE,
    VALVE_STATUS_PDO,
    ControlWord,
    ValveState,
    data_frame,
)
from drivers.scaling import INT16_MAX, INT16_MIN, SETPOINT_FULL_SCALE, CurrentScale

_R = int(ControlWord.RESET)
_pack_setpoint = VALVE_SETPOINT_PDO.pack
_unpack_status = VALVE_STATUS_PDO.unpack


class ValveAmplifierClient(TpdoClient):
    """Encodes the CiA 408-style setpoint RPDO and decodes the amplifier's status TPDO.

    `state` is the device-control state the last status word reported (None before the first);
    a status word with a state code no state has is counted as malformed. EMCY frames of the
    amplifier's node reach `on_emcy` (RigDrivers routes them): counted in `emcy_count`, the last
    in `last_emcy`. `faulted` is true while the status word reports a fault state, and from an
    EMCY with an error code until a reset: an EMCY 0x0000 (error reset), or a control word sent
    with a rising edge of R.
    """

    length = VALVE_STATUS_PDO.size

    def __init__(self, cfg: ValveConfig) -> None:
        super().__init__(cfg.tpdo_cob_id)
        self.last_setpoint_ma = 0.0
        self.rpdo_cob_id = cfg.rpdo_cob_id
        self.scale = CurrentScale(cfg.rated_current_ma)
        self._rated_ma = self.scale.rated_ma  # for CurrentScale's conversions, inlined
        self.status_word = 0
        self.state: ValveState | None = None
        self.actual_ma = float("nan")
        self.control_word = 0  # the last one sent
        self.emcy_count = 0
        self.last_emcy: Emcy | None = None
        self.emcy_latched = False  # an EMCY with an error code, not reset since

    def setpoint_frame(self, current_ma: float, control_word: int, stamp: float) -> can.Message:
        """The RPDO carrying `current_ma` with `control_word`; the caller sends it."""
        if control_word & _R and not self.control_word & _R:
            self.emcy_latched = False  # a fault reset is requested: the device will confirm
        self.control_word = control_word
        rated = self._rated_ma
        c = round(current_ma * SETPOINT_FULL_SCALE / rated)  # CurrentScale.to_raw
        raw = INT16_MIN if c < INT16_MIN else INT16_MAX if c > INT16_MAX else c
        self.last_setpoint_ma = raw * rated / SETPOINT_FULL_SCALE  # what the amplifier receives
        return data_frame(self.rpdo_cob_id, _pack_setpoint(control_word, raw), stamp)

    @property
    def faulted(self) -> bool:
        return (
            bool(self.status_word & STATUS_FAULT) or self.state in FAULT_STATES or self.emcy_latched
        )

    def on_emcy(self, emcy: Emcy) -> None:
        self.emcy_count += 1
        self.last_emcy = emcy
        self.emcy_latched = emcy.code != EMCY_NO_ERROR

    def _accept(self, data: bytes | bytearray) -> bool | None:
        status_word, actual, _ = _unpack_status(data)
        state = VALVE_STATE_BY_CODE[(status_word & STATUS_STATE_MASK) >> STATUS_STATE_SHIFT]
        if state is None:
            return False
        self.status_word = status_word
        self.state = state
        self.actual_ma = actual * self._rated_ma / SETPOINT_FULL_SCALE  # CurrentScale.to_ma
        return True
