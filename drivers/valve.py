"""Client of the servo-valve amplifier: current setpoint out, status and actual current in."""

from __future__ import annotations

import can

from drivers.codec import ValveCodec
from drivers.description import Description
from drivers.pdo import Emcy, TpdoClient
from drivers.protocol import (
    EMCY_NO_ERROR,
    FAULT_STATES,
    ControlWord,
    ValveState,
    data_frame,
)

_R = int(ControlWord.RESET)


class ValveAmplifierClient(TpdoClient):
    """Encodes the CiA 408 set-point RPDO and decodes the amplifier's status TPDO.

    `state` is the device-control state the last status word reported (None before the first);
    a status word with a state code no state has is counted as malformed. EMCY frames of the
    amplifier's node reach `on_emcy` (RigDrivers routes them): counted in `emcy_count`, the last
    in `last_emcy`. `faulted` is true while the status word reports a fault state, and from an
    EMCY with an error code until a reset: an EMCY 0x0000 (error reset), or a control word sent
    with a rising edge of R.
    """

    def __init__(self, desc: Description) -> None:
        self.codec = codec = ValveCodec.of(desc)
        super().__init__(desc.tpdo.cob_id, codec.status_size, codec.counter_offset)
        self.last_setpoint_ma = 0.0
        assert desc.rpdo is not None
        self.rpdo_cob_id = desc.rpdo.cob_id
        self.scale = codec.scale
        self._fault_bit = codec.fault_bit
        self._encode_setpoint, self._decode_status = codec.encode_setpoint, codec.decode_status
        self.status_word = 0
        self.state: ValveState | None = None
        self.actual_ma = float("nan")
        self.control_word = 0  # the last one sent
        self.emcy_count = 0
        self.last_emcy: Emcy | None = None
        self.emcy_latched = False  # an EMCY with an error code, not reset since

    def setpoint_frame(self, current_ma: float, control_word: int, stamp: float) -> can.Message:
        """The RPDO carrying `current_ma` with `control_word`; the caller sends it."""
        return data_frame(self.rpdo_cob_id, self.setpoint_payload(current_ma, control_word), stamp)

    def setpoint_payload(self, current_ma: float, control_word: int) -> bytes:
        """The set-point PDO's payload (an RPDO frame's, or the slave's EtherCAT outputs)."""
        if control_word & _R and not self.control_word & _R:
            self.emcy_latched = False  # a fault reset is requested: the device will confirm
        self.control_word = control_word
        data, self.last_setpoint_ma = self._encode_setpoint(control_word, current_ma)
        return data

    @property
    def local(self) -> bool:
        """The last status word says the amplifier is under local control (CiA 408 bit 4):
        the bus can neither arm nor stop it."""
        return bool(self.status_word & self.codec.local_bit)

    @property
    def faulted(self) -> bool:
        return (
            bool(self.status_word & self._fault_bit)
            or self.state in FAULT_STATES
            or self.emcy_latched
        )

    def on_emcy(self, emcy: Emcy) -> None:
        self.emcy_count += 1
        self.last_emcy = emcy
        self.emcy_latched = emcy.code != EMCY_NO_ERROR

    def _accept(self, data: bytes | bytearray) -> bool | None:
        status = self._decode_status(data)
        if status is None:
            return False
        self.status_word, self.state, self.actual_ma = status
        return True
