"""Client of the servo-valve amplifier: current setpoint out, status and actual current in."""

from __future__ import annotations

import can

from drivers.config import ValveConfig
from drivers.pdo import TpdoClient
from drivers.protocol import STATUS_FAULT, VALVE_STATUS_PDO, encode_setpoint
from drivers.scaling import CurrentScale


class ValveAmplifierClient(TpdoClient):
    """Encodes the CiA 408-style setpoint RPDO and decodes the amplifier's status TPDO."""

    length = VALVE_STATUS_PDO.size

    def __init__(self, cfg: ValveConfig) -> None:
        super().__init__(cfg.tpdo_cob_id)
        self.rpdo_cob_id = cfg.rpdo_cob_id
        self.scale = CurrentScale(cfg.rated_current_ma)
        self.status_word = 0
        self.actual_ma = float("nan")

    def setpoint_frame(self, current_ma: float, control_word: int, stamp: float) -> can.Message:
        """The RPDO carrying `current_ma` with `control_word`; the caller sends it."""
        data = encode_setpoint(control_word, self.scale.to_raw(current_ma))
        return can.Message(
            timestamp=stamp, arbitration_id=self.rpdo_cob_id, data=data, is_extended_id=False
        )

    def quantise(self, current_ma: float) -> float:
        """The current the amplifier actually receives after INT16 encoding."""
        return self.scale.to_ma(self.scale.to_raw(current_ma))

    @property
    def faulted(self) -> bool:
        return bool(self.status_word & STATUS_FAULT)

    def _accept(self, data: bytes | bytearray) -> bool | None:
        status_word, actual, _ = VALVE_STATUS_PDO.unpack(data)
        self.status_word = status_word
        self.actual_ma = self.scale.to_ma(actual)
        return True
