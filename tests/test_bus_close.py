"""Buses are closed on every exit path, also when their link is already dead."""

from __future__ import annotations

import gc
import logging
import sys

import can
import pytest

from ehs_bench.bench import close_bus


class _DeadLinkBus(can.BusABC):
    """A bus whose shutdown fails as python-can-remote's does once its server is gone."""

    def __init__(self) -> None:
        super().__init__(channel="dead")
        self.calls = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("not connected")

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False

    def shutdown(self) -> None:
        self.calls += 1
        if self._is_shutdown:
            return
        raise OSError(107, "Transport endpoint is not connected")


def test_a_bus_whose_shutdown_fails_is_closed_once_and_quietly(
    caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    bus = _DeadLinkBus()
    with caplog.at_level(logging.WARNING, logger="can"):
        why = close_bus(bus)
        assert why == "OSError: [Errno 107] Transport endpoint is not connected"
        hook, seen = sys.unraisablehook, []
        sys.unraisablehook = seen.append  # what "Exception ignored in __del__" would print
        try:
            del bus
            gc.collect()
        finally:
            sys.unraisablehook = hook
    assert seen == []
    assert "not properly shut down" not in caplog.text
    assert capsys.readouterr().err == ""


def test_a_healthy_bus_is_shut_down() -> None:
    bus = can.Bus(interface="virtual", channel="close-bus-test")
    assert close_bus(bus) == ""
    assert bus._is_shutdown  # python-can's own flag: BusABC.__del__ reads it
