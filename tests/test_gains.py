"""The one gains merge (`ehs_bench.gains.merge_gains`): overrides over raw gains, validated
against the controller's Gains, the error naming the flag or the file."""

from __future__ import annotations

import pytest

from ehs_bench.controllers.pi_ff import PIFF, PIFFGains
from ehs_bench.core.loading import ConfigError
from ehs_bench.gains import merge_gains


def test_overrides_replace_raw_gains_key_by_key() -> None:
    gains, merged = merge_gains(PIFF, {"kp": 1000.0, "ki": 5.0}, {"kp": 2000})
    assert isinstance(gains, PIFFGains)
    assert (gains.kp, gains.ki, gains.kff) == (2000.0, 5.0, 100.0)  # kff: the default
    assert merged == {"kp": 2000, "ki": 5.0}


def test_the_raw_mapping_is_not_changed() -> None:
    raw = {"kp": 1000.0}
    merge_gains(PIFF, raw, {"kp": 3.0})
    assert raw == {"kp": 1000.0}


def test_a_bad_override_names_the_flag() -> None:
    with pytest.raises(ConfigError) as exc:
        merge_gains(PIFF, {"kp": 1000.0}, {"ki": "fast"}, where="exp.yaml")
    assert str(exc.value).startswith("--set ki: ") and str(exc.value).endswith("(pi_ff gains)")


def test_an_unknown_override_names_the_flag_and_the_known_keys() -> None:
    with pytest.raises(ConfigError, match=r"^--set kq: .*kp") as exc:
        merge_gains(PIFF, {}, {"kq": 1.0}, where="exp.yaml")
    assert "exp.yaml" not in str(exc.value)


def test_a_bad_raw_gain_names_the_file() -> None:
    with pytest.raises(ConfigError) as exc:
        merge_gains(PIFF, {"kp": "x"}, {"ki": 1.0}, where="exp.yaml")
    assert str(exc.value).startswith("exp.yaml: controller.gains.kp: ")
    with pytest.raises(ConfigError, match=r"^exp\.yaml: controller\.gains\.kp: "):
        merge_gains(PIFF, {"kp": "x"}, {}, where="exp.yaml")


def test_without_a_file_every_problem_is_the_flags() -> None:
    with pytest.raises(ConfigError, match=r"^--grid kp: .*\(pi_ff gains\)$"):
        merge_gains(PIFF, {"kp": "x"}, {"ki": 1.0}, flag="--grid")
    with pytest.raises(ConfigError, match=r"^--grid kp=1, ki=x: ki: .*\(pi_ff gains\)$"):
        merge_gains(PIFF, {}, {"kp": 1, "ki": "x"}, flag="--grid kp=1, ki=x:")
