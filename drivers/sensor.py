"""Client of one transducer (LVDT, pressure, load cell) that answers SYNC with a TPDO."""

from __future__ import annotations

from drivers.config import SensorConfig
from drivers.pdo import TpdoClient
from drivers.protocol import SENSOR_PDO
from drivers.scaling import LinearScale


class SensorClient(TpdoClient):
    """Decodes a sensor's raw ADC counts into SI units; holds the last good sample while stale."""

    length = SENSOR_PDO.size

    def __init__(self, name: str, cfg: SensorConfig) -> None:
        super().__init__(cfg.tpdo_cob_id)
        self.name = name
        self.scale = LinearScale(cfg.range_min, cfg.range_max, cfg.bits)
        self.value = float("nan")  # SI
        self.raw = -1
        self.status = 0

    def _accept(self, data: bytes | bytearray) -> bool:
        raw, status, _ = SENSOR_PDO.unpack(data)
        if raw > self.scale.max_count:
            return False
        self.raw = raw
        self.status = status
        self.value = self.scale.to_si(raw)
        return True
