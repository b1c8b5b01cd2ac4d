"""The one command-line value grammar (`--set`, `--grid`, `--inject` parameters)."""

from __future__ import annotations

import math

import pytest

from ehs_bench.core.loading import ConfigError
from ehs_bench.core.values import number_text, read_assignments, read_values, value_text


def one(text: str) -> tuple[str, object]:
    return next(iter(read_assignments([text]).items()))


def test_set_values_read_as_yaml_1_2() -> None:
    assert one("kp=2e3") == ("kp", 2000.0)
    assert one("kp = 1500.5") == ("kp", 1500.5)
    assert one("observer_substeps=8") == ("observer_substeps", 8)
    assert one("anti_windup=false") == ("anti_windup", False)
    assert one("alpha_dot_cutoff_hz=null") == ("alpha_dot_cutoff_hz", None)
    assert one("coupling_weights=[1, 1, 0, 1]") == ("coupling_weights", [1, 1, 0, 1])
    assert one("dlc=0x10") == ("dlc", 16)
    assert one("sensor=lvdt") == ("sensor", "lvdt")
    assert one("flag=no") == ("flag", "no")  # YAML 1.1's `no` is a string in 1.2
    assert read_assignments(["kp=2000", "ki=20"]) == {"kp": 2000, "ki": 20}


@pytest.mark.parametrize("bad", ["kp", "=3", "kp={a: 1}", "kp=[1,"])
def test_a_bad_assignment_names_the_flag(bad: str) -> None:
    with pytest.raises(ConfigError, match=r"^--set"):
        read_assignments([bad])


def test_a_key_given_twice_is_refused() -> None:
    with pytest.raises(ConfigError, match="--set kp: given twice"):
        read_assignments(["kp=1", "kp=2"])


def test_grid_values_are_comma_separated_values_of_the_same_grammar() -> None:
    assert read_values("1500,3e3,null,true,[1,2]") == [1500, 3000.0, None, True, [1, 2]]
    for bad in ("", "{a: 1}", "[1,"):
        with pytest.raises(ConfigError, match=r"^--grid kp"):
            read_values(bad, "--grid", "kp")


@pytest.mark.parametrize(
    "value", [1500.0, 1e-05, 20, None, True, False, [1, 2.5], math.inf, -math.inf, "lvdt"]
)
def test_value_text_reads_back_to_the_same_value(value: object) -> None:
    assert one(f"k={value_text(value)}")[1] == value


def test_number_text() -> None:
    assert number_text(0.00123, scale=1e3) == "1.2300"
    assert number_text(None) == "n/a" and number_text(math.nan, width=5) == "  n/a"
    assert number_text(2.5, ".1f", width=6) == "   2.5"
