"""Re-running a log's controller offline (bit for bit with the logged one), with another
controller or gains (a comparison), and the closed loop again on the logged simulated rig."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ehs_bench import cli
from ehs_bench.controllers import REGISTRY, Command, Controller, Measurement
from ehs_bench.controllers.pi_ff import PIFFGains
from ehs_bench.core.loading import ConfigError
from ehs_bench.core.values import read_assignments
from ehs_bench.logread import read_log
from ehs_bench.references import RefSample
from ehs_bench.rerun import compare, rerun, rerun_closed_loop

ROOT = Path(__file__).resolve().parent.parent
CASES = ROOT / "configs" / "cases"
QUICKSTART = ROOT / "configs" / "experiments" / "quickstart.yaml"

# each controller on its chapter's rig; the ch4 case has the rotational load, the ch5 case
# noise on rig B; several of them saturate within 0.3 s (backstepping_hgo always, clf most of
# the time, blf_dob at times), which exercises the observers' "previous command, clamped"
CASE_OF = {
    "pi_ff": QUICKSTART,
    "passivity_hgo": CASES / "ch3" / "case1.yaml",
    "backstepping_hgo": CASES / "ch3" / "case1.yaml",
    "flatness": CASES / "ch4" / "case4.yaml",
    "flatness_dob": CASES / "ch4" / "case4.yaml",
    "flatness_friedland": CASES / "ch4" / "case4.yaml",
    "clf": CASES / "ch5" / "case6.yaml",
    "blf": CASES / "ch5" / "case6.yaml",
    "blf_hgdob": CASES / "ch5" / "case6.yaml",
    "blf_dob": CASES / "ch5" / "case6.yaml",
}


def run_json(*argv: str) -> tuple[int, dict[str, Any]]:
    """`ehs-bench run ... --json` in this process: exit code and the summary."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = cli.main(["run", *argv, "--json"])
    return code, json.loads(out.getvalue())


def make_log(out: Path, exp: Path, controller: str | None = None, *extra: str) -> Path:
    argv = [str(exp), "--duration", "0.3", "--force-gains", "--out", str(out), *extra]
    if controller:
        argv += ["--controller", controller]
    code, s = run_json(*argv)
    assert code in (cli.EXIT_OK, cli.EXIT_TRIPPED), s
    assert s["n_cycles"] > 0
    return Path(s["log"])


@pytest.fixture(scope="module")
def quickstart_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_log(tmp_path_factory.mktemp("quickstart"), QUICKSTART)


# -- the bit-exact rerun -------------------------------------------------------------------
def test_every_registered_controller_has_a_case() -> None:
    assert set(CASE_OF) == set(REGISTRY)


@pytest.mark.parametrize("name", sorted(CASE_OF))
def test_rerun_with_the_logged_controller_is_bit_exact(name: str, tmp_path: Path) -> None:
    path = make_log(tmp_path, CASE_OF[name], name)
    log = read_log(path)
    r = rerun(path)
    assert r.controller == r.logged_controller == name
    assert r.same_config
    n = log.summary["n_cycles"]
    assert r.comparison.n == n == len(r.rerun_ma) > 0
    logged = log.cycles["current.requested_ma"]
    same_bits = (logged.view(np.uint64) == r.rerun_ma.view(np.uint64)) | (
        np.isnan(logged) & np.isnan(r.rerun_ma)
    )
    assert same_bits.all(), f"first difference at cycle {int(np.argmin(same_bits))}"
    assert r.exact and r.comparison.first_difference is None
    assert r.internals_differ == ()  # every logged internal too, bit for bit
    assert "bit for bit" in r.report()


class ProbeGains(PIFFGains):
    pass


class Probe(Controller):
    """PI+FF that also hands back every input it was given, as internals: a rerun that gives
    it the same internals, bit for bit, rebuilt each Measurement, stale tuple (in its order),
    RefSample and t exactly."""

    name = "probe"
    summary = "test probe: PI+FF, logs its inputs"
    equations = "-"
    Gains = ProbeGains
    needs = ("position_m",)
    SENSORS = ("lvdt", "pressure_a", "pressure_b", "pressure_supply", "load_cell")
    internal_names = ("t", "stale_code", *Measurement.FIELDS, "rx", "rv", "ra", "rj", "acc")

    def reset(self) -> None:
        self.acc = 0.0

    def step(self, t: float, meas: Measurement, ref: RefSample) -> Command:
        code = 0
        for s in meas.stale:  # the names, in order
            code = code * 8 + self.SENSORS.index(s) + 1
        values = [getattr(meas, f) for f in Measurement.FIELDS]
        # a state that depends on every input, so one inexact input anywhere shows later
        self.acc = 0.5 * self.acc + sum(v for v in values if math.isfinite(v)) * 1e-12 + code
        e = ref.x - meas.position_m
        u = self.gains.kp * e + self.gains.kff * ref.v + 1e-9 * self.acc
        return Command(u, (t, float(code), *values, ref.x, ref.v, ref.a, ref.j, self.acc))


def test_rerun_rebuilds_measurements_stale_flags_and_references_exactly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, write_rig
) -> None:
    monkeypatch.setitem(REGISTRY, "probe", Probe)
    # frames of two pressure transducers lost at random: their values are held, and they are
    # stale in some cycles, alone or together (the probe needs the position only, and with the
    # chamber pressure limit off nothing else reads them: three losses in a row do not trip)
    rig = write_rig({"safety": {"pressure_max_pa": None}})
    path = make_log(
        tmp_path,
        QUICKSTART,
        "probe",
        "--rig",
        str(rig),
        "--inject",
        "frame_loss@0.02:p=0.3,sensor=pressure_a",
        "--inject",
        "frame_loss@0.05:p=0.3,sensor=pressure_b",
    )
    log = read_log(path)
    assert log.cycles["stale.pressure_a"].any() and log.cycles["stale.pressure_b"].any()
    assert (log.cycles["stale.pressure_a"] & log.cycles["stale.pressure_b"]).any()
    r = rerun(path)
    assert r.exact and r.internals_differ == ()
    codes = r.internals["stale_code"]
    assert set(np.unique(codes)) >= {0.0, 2.0, 3.0, 2.0 * 8 + 3.0}
    assert np.array_equal(r.internals["t"], log.cycles["t"])


# -- another controller, other gains -------------------------------------------------------
def test_rerun_with_another_controller_compares(quickstart_log: Path) -> None:
    r = rerun(quickstart_log, controller="flatness")
    assert r.controller == "flatness" and r.logged_controller == "pi_ff"
    assert not r.same_config and not r.exact
    c = r.comparison
    assert c.n == len(r.logged_ma) == len(r.rerun_ma) and c.n_equal < c.n
    assert c.first_difference is not None
    assert c.rms_diff_ma > 0 and c.max_abs_diff_ma >= c.rms_diff_ma
    assert -1.0 <= c.correlation <= 1.0
    text = r.report()
    assert "flatness" in text and "rms difference" in text and "correlation" in text
    json.dumps(r.as_dict(), allow_nan=False)  # strict JSON for --json
    assert r.internals_differ is None
    assert set(r.internals) == set(REGISTRY["flatness"].internal_names)


def test_rerun_with_kp_overridden_differs(quickstart_log: Path) -> None:
    r = rerun(quickstart_log, overrides={"kp": 2000})
    assert r.gains["kp"] == 2000.0 and r.logged_gains["kp"] == 1500.0
    assert r.gains["ki"] == r.logged_gains["ki"]  # the others stay as logged
    assert not r.same_config and not r.exact
    assert r.comparison.max_abs_diff_ma > 0
    assert 0.9 < r.comparison.correlation <= 1.0
    assert "kp=2000.0" in r.report()
    # the logged value again: the same config, exact
    same = rerun(quickstart_log, overrides=read_assignments(["kp=1500"]))
    assert same.same_config and same.exact


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"kpp": 2000}, r"^--set kpp: unknown key; did you mean 'kp'\?"),
        ({"kp": "fast"}, r"^--set kp: .*valid number"),
        ({"anti_windup": 3}, r"^--set anti_windup: .*valid boolean"),
    ],
)
def test_rerun_refuses_bad_gains_naming_the_key(
    quickstart_log: Path, overrides: dict[str, Any], message: str
) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        rerun(quickstart_log, overrides=overrides)
    assert "\n" not in str(info.value)


def test_rerun_refuses_an_unknown_controller(quickstart_log: Path) -> None:
    with pytest.raises(ConfigError, match=r"^--controller: unknown controller 'nope'"):
        rerun(quickstart_log, controller="nope")


def test_compare_is_bitwise() -> None:
    a = np.array([1.0, math.nan, 0.0, 2.0])
    assert compare(a, a.copy()).exact
    assert not compare(a, np.array([1.0, math.nan, -0.0, 2.0])).exact  # -0.0 is not 0.0
    c = compare(a, np.array([1.0, 5.0, 0.0, 2.5]))
    assert c.n_equal == 2 and c.first_difference == 1 and c.n_finite == 3
    assert c.max_abs_diff_ma == 0.5


# -- closed loop ---------------------------------------------------------------------------
def test_closed_loop_rerun_reproduces_the_logged_run(quickstart_log: Path, tmp_path: Path):
    r = rerun_closed_loop(quickstart_log, out_dir=tmp_path)
    assert r.rerun_log_path.parent == tmp_path and r.rerun_log_path.exists()
    assert r.same_config and r.reproduced
    logged, new = r.logged_summary, r.rerun_summary
    assert new["metrics"] == logged["metrics"]  # exactly: lockstep is deterministic
    assert new["metrics_true"] == logged["metrics_true"]
    assert new["n_cycles"] == logged["n_cycles"] and new["status"] == logged["status"]
    assert r.commands.exact and r.commands.n == logged["n_cycles"]
    assert all(m["diff"] == 0.0 for g in r.metrics.values() for m in g.values())
    json.dumps(r.as_dict(), allow_nan=False)
    assert "reproduced" in r.report()


def test_closed_loop_rerun_with_other_gains_differs(quickstart_log: Path, tmp_path: Path):
    r = rerun_closed_loop(quickstart_log, overrides={"kp": 3000.0}, out_dir=tmp_path)
    assert not r.same_config and not r.reproduced and not r.metrics_equal
    assert r.rerun_summary["metrics"] != r.logged_summary["metrics"]
    assert r.rerun_summary["status"] == "completed"
    assert not r.commands.exact
    assert read_log(r.rerun_log_path).experiment["controller"]["gains"]["kp"] == 3000.0


def test_a_hardware_log_reruns_offline_only(quickstart_log: Path, tmp_path: Path) -> None:
    """A log from a real rig (no `simulation`, no `model`): the offline rerun works for a
    controller that needs no model, refuses a model-based one, and the closed loop refuses."""
    from ehs_bench.config import load_rig
    from ehs_bench.recorder import CycleLayout, Recorder

    rig = load_rig(ROOT / "configs" / "rigs" / "rig_a_socketcan.yaml")
    assert rig.simulation is None and rig.model is None
    meta = read_log(quickstart_log).metadata
    config = dict(meta["config"]) | {"rig": json.dumps(rig.config.model_dump(mode="json"))}
    path = tmp_path / "hardware.mcap"
    rec = Recorder(path, CycleLayout(()), {"config": config, "run": meta["run"]})
    rec.close()
    r = rerun(path)
    assert r.same_config and r.exact and r.comparison.n == 0
    with pytest.raises(ConfigError, match="flatness is model-based"):
        rerun(path, controller="flatness")
    with pytest.raises(ConfigError, match="needs a simulated rig"):
        rerun_closed_loop(path, out_dir=tmp_path)
