"""`run --live`: a real WebSocket client (the `websockets` package) against the SDK's server
in the log writer; and the shipped Foxglove layout names only topics and fields a run's log has.

The protocol: foxglove-sdk 0.30.3's server refuses the subprotocol `foxglove.websocket.v1`
(HTTP 400) and takes `foxglove.sdk.v1`, its successor with the same framing (JSON
serverInfo / advertise / subscribe, binary message data: opcode 0x01, subscription id u32,
log time u64, payload). The client offers both and speaks the one the server picks."""

from __future__ import annotations

import json
import math
import re
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from ehs_bench.cli.parser import live_address
from ehs_bench.logread import read_log
from tests.conftest import CONFIGS
from tests.logutil import _plain

LAYOUT = CONFIGS / "foxglove" / "bench.json"
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
MESSAGE_DATA = 0x01  # server -> client binary opcode
DURATION_S = 2.0


def _flatten(msg: dict[str, Any]) -> dict[str, Any]:
    """{"measurement": {"position_m": v}} -> {"measurement.position_m": v} (RunLog's names)."""
    out: dict[str, Any] = {}
    for key, value in msg.items():
        if isinstance(value, dict):
            out.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            out[key] = value
    return out


def _start_run(out: Path) -> tuple[subprocess.Popen[str], int]:
    """A paced lockstep quickstart run serving live on 127.0.0.1, any free port (the OS's
    choice, so parallel tests never collide); returns the process and the port it printed."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ehs_bench.cli",
            "run",
            str(CONFIGS / "experiments" / "quickstart.yaml"),
            "--mode",
            "lockstep",
            "--duration",
            str(DURATION_S),
            "--out",
            str(out),
            "--json",
            "--live",
            "127.0.0.1:0",
            "--live-pace",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    for line in proc.stderr:
        found = re.search(r"live: ws://127\.0\.0\.1:(\d+)", line)
        if found:
            return proc, int(found.group(1))
    proc.wait(30)
    raise AssertionError(f"no live line; exit {proc.returncode}")


def _watch(port: int) -> tuple[dict[str, Any], list[tuple[int, dict[str, Any]]], bytes]:
    """Connect, read the advertisement, subscribe to /bench/cycle, collect message-data
    frames until the server goes away with the run's end. Returns the channel advertised,
    the (log time ns, decoded message) pairs and the first raw payload."""
    url = f"ws://127.0.0.1:{port}"
    with connect(url, subprotocols=SUBPROTOCOLS, open_timeout=10) as ws:  # type: ignore[arg-type]
        assert ws.subprotocol in SUBPROTOCOLS
        channels: dict[str, dict[str, Any]] = {}
        deadline = time.monotonic() + 10
        while "/bench/cycle" not in channels:
            assert time.monotonic() < deadline, f"advertised only {sorted(channels)}"
            frame = ws.recv(timeout=10)
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
        channel = channels["/bench/cycle"]
        ws.send(
            json.dumps(
                {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel["id"]}]}
            )
        )
        # the advertised ros2msg schema, decoded by an independent CDR reader (mcap_ros2's)
        schema = Schema(
            id=1,
            name=channel["schemaName"],
            encoding=channel["schemaEncoding"],
            data=channel["schema"].encode(),
        )
        decode = DecoderFactory().decoder_for(channel["encoding"], schema)
        assert decode is not None
        got: list[tuple[int, dict[str, Any]]] = []
        first = b""
        try:
            while True:
                frame = ws.recv(timeout=30)
                if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                    sub, log_ns = struct.unpack_from("<IQ", frame, 1)
                    assert sub == 7
                    payload = frame[13:]
                    first = first or payload
                    got.append((log_ns, _plain(decode(payload))))
        except ConnectionClosed:
            pass
    return channel, got, first


@pytest.mark.realtime  # paced to the wall clock: a person could watch it
def test_live_client_receives_the_logged_cycles(tmp_path: Path) -> None:
    wall0 = time.monotonic()
    proc, port = _start_run(tmp_path)
    try:
        channel, got, first = _watch(port)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    wall = time.monotonic() - wall0
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout)
    assert summary["status"] == "completed"
    assert wall >= 0.9 * DURATION_S, f"--live-pace: {DURATION_S} s simulated took {wall:.2f} s"

    assert channel["encoding"] == "cdr"
    assert channel["schemaEncoding"] == "ros2msg"
    assert "ehs_bench/CycleMeasurement measurement" in channel["schema"]
    assert first.startswith(b"\x00\x01\x00\x00")  # CDR, little-endian

    log = read_log(summary["log"])
    n_logged = len(log.cycles["cycle"])
    # subscribed a few ms after the server came up: all but the first cycles arrive, in order
    assert len(got) >= 0.8 * n_logged, (len(got), n_logged)
    cycles = [m["cycle"] for _, m in got]
    assert cycles == list(range(cycles[0], cycles[0] + len(cycles)))
    # to the end: the writer gives the server LIVE_DRAIN_S before it closes the connections;
    # on a stalled machine the last batch (10 cycles, paced) may still be cut off there
    assert n_logged - 1 - cycles[-1] <= 10, (cycles[-1], n_logged)
    for log_ns, msg in got:
        flat = _flatten(msg)
        n = flat["cycle"]
        assert log.cycles["cycle"][n] == n
        assert log_ns == round(flat["t"] * 1e9)  # lockstep: the log time is control time
        assert set(flat) == set(log.cycles), set(flat) ^ set(log.cycles)
        for name, value in flat.items():
            logged = log.cycles[name][n]
            if isinstance(value, float) and math.isnan(value):
                assert math.isnan(logged), name
            else:
                assert value == logged, (name, n, value, logged)


def _layout_refs(layout: dict[str, Any]) -> tuple[set[str], dict[str, str]]:
    """Every message path the layout's panels plot or show, and its user scripts' sources."""
    paths: set[str] = set()
    for config in layout["configById"].values():
        paths.update(p["value"] for p in config.get("paths", []))
        if "topicPath" in config:
            paths.add(config["topicPath"])
    scripts = {k: v["sourceCode"] for k, v in layout.get("userNodes", {}).items()}
    return paths, scripts


def test_layout_names_only_what_the_log_has(tmp_path: Path) -> None:
    """bench.json is JSON in Foxglove's exported-layout shape; every topic and field it plots
    is in a quickstart run's log (topics from the MCAP, fields from RunLog), or is the output
    of its own user script, whose inputs and fields are checked the same way. Foxglove itself
    cannot run here: that it loads in the app was not checked."""
    layout = json.loads(LAYOUT.read_text())
    assert set(layout) >= {"configById", "layout", "globalVariables", "userNodes"}

    def leaves(node: Any) -> list[str]:
        if isinstance(node, str):
            return [node]
        return leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])

    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "ehs_bench.cli",
            "run",
            str(CONFIGS / "experiments" / "quickstart.yaml"),
            "--duration",
            "0.05",
            "--out",
            str(tmp_path),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    log = read_log(json.loads(proc.stdout)["log"])
    with open(log.path, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    events = {"t", "cycle", "kind", "message", "data"}

    paths, scripts = _layout_refs(layout)
    outputs: dict[str, set[str]] = {}
    for name, source in scripts.items():
        inputs = json.loads(re.search(r"inputs = (\[.*?\]);", source).group(1))
        assert set(inputs) <= topics, name
        for group, key in re.findall(r"msg\.(\w+)\.(\w+)", source):
            assert f"{group}.{key}" in log.cycles, (name, group, key)
        output = re.search(r'output = "(.*?)";', source).group(1)
        assert output.startswith("/studio_script/")
        fields = re.search(r"type Output = \{(.*?)\}", source).group(1)
        outputs[output] = set(re.findall(r"(\w+):", fields))
    assert paths
    for path in paths:
        topic, _, field = path.partition(".")
        if topic in outputs:
            assert field in outputs[topic], path
        else:
            assert topic in topics, path
            if topic == "/bench/cycle":
                assert field in log.cycles, path
            elif topic == "/bench/events":
                assert not field or field in events, path


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("8765", ("127.0.0.1", 8765)),
        ("127.0.0.1:0", ("127.0.0.1", 0)),
        ("0.0.0.0:9000", ("0.0.0.0", 9000)),
        ("[::1]:8765", ("::1", 8765)),
    ],
)
def test_live_address(text: str, expected: tuple[str, int]) -> None:
    assert live_address(text) == expected


@pytest.mark.parametrize("text", ["abc", ":", "host:", "1:70000", "-1"])
def test_live_address_refused(text: str) -> None:
    with pytest.raises(Exception, match="expected \\[HOST:\\]PORT"):
        live_address(text)
