"""Random frames on the bus — any id, any length, any bytes, any flags — never break the bench.

A rogue node on the simulated rig's bus sends hypothesis-drawn frames every cycle of a lockstep
run. Whatever it sends, no exception escapes (the run ends completed or tripped, never with an
internal error), and no setpoint the bench sends asks for more than the current limit.
"""

from __future__ import annotations

import can
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehs_bench import cli
from ehs_bench.core.loading import read_yaml
from sim_target.target import SimTarget

from .conftest import QUICKSTART, RIG_A
from .logutil import decoded

frames = st.lists(
    st.builds(
        lambda ext, cob, data, rtr, err: (ext, cob if ext else cob & 0x7FF, data, rtr, err),
        st.booleans(),
        st.integers(0, (1 << 29) - 1),
        st.binary(min_size=0, max_size=8),
        st.booleans(),
        st.booleans(),
    ),
    min_size=1,
    max_size=400,
)


@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
@given(rogue=frames, per_cycle=st.integers(1, 8))
def test_random_frames_never_escape_or_exceed_the_limit(tmp_path_factory, rogue, per_cycle):
    tmp = tmp_path_factory.mktemp("rogue")
    exp = tmp / "exp.yaml"
    data = read_yaml(QUICKSTART)
    data["rig"] = str(RIG_A)
    data["duration_s"] = 0.2
    exp.write_text(yaml.safe_dump(data))
    original = SimTarget.poll
    state = {"i": 0, "bus": None}

    def poll(self):
        if state["bus"] is None:
            state["bus"] = can.Bus(
                interface="ehs_loopback",
                channel=self.bus.channel_info.removeprefix("ehs loopback channel "),
            )
        for _ in range(per_cycle):
            if state["i"] >= len(rogue):
                break
            ext, cob, payload, rtr, err = rogue[state["i"]]
            state["i"] += 1
            state["bus"].send(
                can.Message(
                    arbitration_id=cob,
                    data=payload,
                    dlc=len(payload),
                    is_extended_id=ext,
                    is_remote_frame=rtr,
                    is_error_frame=err,
                    check=False,
                )
            )
        original(self)

    SimTarget.poll = poll
    try:
        code = cli.main(["run", str(exp), "--json", "--out", str(tmp)])
    finally:
        SimTarget.poll = original
        if state["bus"] is not None:
            state["bus"].shutdown()
    assert code in (cli.EXIT_OK, cli.EXIT_TRIPPED)  # never 1: nothing escaped
    (log,) = tmp.glob("*.mcap")
    rated, limit = 20.0, 20.0  # sim_rig_a: rated 20 mA, limit 20 mA
    for f in decoded(log, "/can/frames"):
        if f["direction"] == "tx" and f["id"] == 0x201:
            raw = int.from_bytes(bytes.fromhex(f["data"])[2:4], "little", signed=True)
            assert abs(raw * rated / 16384) <= limit + 1e-9
    for c in decoded(log, "/bench/cycle"):
        assert abs(c["current"]["applied_ma"]) <= limit
