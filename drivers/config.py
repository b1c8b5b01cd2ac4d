"""Typed description of the rig's CAN devices, read from the rig YAML by drivers and twins alike."""

from __future__ import annotations

from pydantic import Field, model_validator

from drivers.protocol import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    NMT_COB_ID,
    RPDO1_BASE,
    SYNC_COB_ID,
    TPDO1_BASE,
)
from drivers.schema import Strict

NodeId = Field(ge=1, le=127, description="CANopen node id (1..127)")
CobId = Field(default=None, ge=1, le=0x7FF, description="11-bit COB-id; default from the node id")


def _heartbeat_ms():
    return Field(
        default=100,
        ge=0,
        le=65535,
        description="heartbeat producer period [ms] (NMT state on 0x700 + node); 0 = none",
    )


BusOption = str | int | float | bool


class BusConfig(Strict):
    """Which python-can bus the bench opens; drivers and twins are handed it, never open one."""

    interface: str = Field(
        default="ehs_loopback",
        description="python-can interface: ehs_loopback or virtual (simulated rig, one process), "
        "remote (python-can-remote), socketcan, pcan, kvaser, ...",
    )
    channel: str = Field(default="ehs-sim", description="python-can channel, e.g. can0")
    bitrate: int | None = Field(default=None, gt=0, description="bit/s, for interfaces that set it")
    options: dict[str, BusOption] = Field(
        default_factory=dict, description="extra keyword arguments passed to can.Bus"
    )

    @model_validator(mode="after")
    def _not_own(self) -> BusConfig:
        if self.options.get("receive_own_messages"):
            raise ValueError(
                "options.receive_own_messages: expected false (or absent): the bench would "
                "take its own frames for a second master's (safety.foreign_master)"
            )
        return self


class SensorConfig(Strict):
    """A transducer that answers SYNC with one TPDO of raw ADC counts."""

    node_id: int = NodeId
    cob_id: int | None = CobId
    range_min: float = Field(description="SI value at count 0 (m, Pa or N)")
    range_max: float = Field(description="SI value at the top count")
    bits: int = Field(ge=1, le=32, description="ADC resolution in bits")
    heartbeat_ms: int = _heartbeat_ms()

    @model_validator(mode="after")
    def _range(self) -> SensorConfig:
        if not self.range_max > self.range_min:
            raise ValueError(
                f"range_max: must be greater than range_min (got range_min {self.range_min:g}, "
                f"range_max {self.range_max:g})"
            )
        return self

    @property
    def tpdo_cob_id(self) -> int:
        return self.cob_id if self.cob_id is not None else TPDO1_BASE + self.node_id


class SensorsConfig(Strict):
    """The rig's transducers; supply pressure and load cell are optional."""

    lvdt: SensorConfig = Field(description="piston position [m]")
    pressure_a: SensorConfig = Field(description="chamber A pressure [Pa]")
    pressure_b: SensorConfig = Field(description="chamber B pressure [Pa]")
    pressure_supply: SensorConfig | None = Field(default=None, description="supply pressure [Pa]")
    load_cell: SensorConfig | None = Field(default=None, description="rod force [N]")

    def present(self) -> dict[str, SensorConfig]:
        """The configured sensors by name, in a fixed order."""
        out = {"lvdt": self.lvdt, "pressure_a": self.pressure_a, "pressure_b": self.pressure_b}
        if self.pressure_supply is not None:
            out["pressure_supply"] = self.pressure_supply
        if self.load_cell is not None:
            out["load_cell"] = self.load_cell
        return out


class ValveConfig(Strict):
    """The servo-valve amplifier: setpoint RPDO in, status TPDO out (CiA 408 style)."""

    node_id: int = NodeId
    setpoint_cob_id: int | None = CobId
    status_cob_id: int | None = CobId
    rated_current_ma: float = Field(gt=0, description="current at setpoint 16384 [mA]")
    current_limit_ma: float = Field(
        gt=0, description="saturation applied after the controller [mA]"
    )
    heartbeat_ms: int = _heartbeat_ms()
    heartbeat_consumer_ms: int = Field(
        default=300,
        ge=0,
        le=65535,
        description="consumer heartbeat time [ms] (CiA 301 0x1016) the amplifier watches the "
        "master's heartbeat with: none for this long and, with its output enabled, it faults "
        "(EMCY 0x8130, 0 mA); 0 = off",
    )

    @model_validator(mode="after")
    def _limit(self) -> ValveConfig:
        if self.current_limit_ma > self.rated_current_ma:
            raise ValueError(
                f"current_limit_ma: {self.current_limit_ma:g} mA exceeds rated_current_ma "
                f"{self.rated_current_ma:g} mA: the amplifier's output saturates at its rated "
                "current, so the bench would log currents the valve never gets"
            )
        return self

    @property
    def rpdo_cob_id(self) -> int:
        return (
            self.setpoint_cob_id if self.setpoint_cob_id is not None else RPDO1_BASE + self.node_id
        )

    @property
    def tpdo_cob_id(self) -> int:
        return self.status_cob_id if self.status_cob_id is not None else TPDO1_BASE + self.node_id


class MasterConfig(Strict):
    """The bench as NMT master: its node id and the heartbeat it produces, which the valve
    amplifier consumes (a bench that dies goes silent, and the amplifier takes its output off)."""

    node_id: int = Field(
        default=127, ge=1, le=127, description="the bench's node id (heartbeat on 0x700 + node)"
    )
    heartbeat_ms: int = Field(
        default=100,
        ge=0,
        le=65535,
        description="heartbeat producer period [ms], on the frames' clock (simulated time in "
        "lockstep); 0 = none",
    )


class DevicesConfig(Strict):
    """Everything on the bus: what both the drivers and the simulated twins are built from."""

    sync_cob_id: int = Field(default=SYNC_COB_ID, ge=1, le=0x7FF, description="SYNC COB-id")
    master: MasterConfig = Field(
        default_factory=MasterConfig, description="the bench's own node: id, heartbeat"
    )
    valve: ValveConfig
    sensors: SensorsConfig

    @model_validator(mode="after")
    def _unique_ids(self) -> DevicesConfig:
        consumer, producer = self.valve.heartbeat_consumer_ms, self.master.heartbeat_ms
        if consumer and (not producer or consumer <= producer):
            raise ValueError(
                f"valve.heartbeat_consumer_ms: {consumer} ms must exceed the master's heartbeat "
                f"period (master.heartbeat_ms {producer} ms"
                f"{': none is produced' if not producer else ''}), or be 0 (off)"
            )
        present = self.sensors.present()
        nodes: dict[int, str] = {
            self.master.node_id: "master.node_id",
            self.valve.node_id: "valve.node_id",
        }
        if self.valve.node_id == self.master.node_id:
            raise ValueError(
                f"valve.node_id: node id {self.valve.node_id} is already used by master.node_id"
            )
        for n, s in present.items():
            key = f"sensors.{n}.node_id"
            if s.node_id in nodes:
                raise ValueError(
                    f"{key}: node id {s.node_id} is already used by {nodes[s.node_id]}"
                )
            nodes[s.node_id] = key
        ids: dict[int, str] = {NMT_COB_ID: "NMT", self.sync_cob_id: "sync_cob_id"}
        pairs = [
            ("valve.setpoint_cob_id", "", self.valve.rpdo_cob_id),
            ("valve.status_cob_id", "", self.valve.tpdo_cob_id),
        ]
        pairs += [(f"sensors.{n}.cob_id", "", s.tpdo_cob_id) for n, s in present.items()]
        # every node's EMCY and heartbeat COB-ids follow from its node id
        for node, key in nodes.items():
            pairs.append((key, "its EMCY ", EMCY_BASE + node))
            pairs.append((key, "its heartbeat ", HEARTBEAT_BASE + node))
        for key, what, cob in pairs:
            if cob in ids:
                raise ValueError(f"{key}: {what}COB-id 0x{cob:03X} is already used by {ids[cob]}")
            ids[cob] = f"{key} ({what.strip()})" if what else key
        return self
