"""What `narrow` refuses and says, to the figure: the rig's own limits are accepted as they are (an envelope
equal to the rig is no widening), every widening is named with its unit, every refusal is one line with
the key, and the rig's arrays come back untouched. These are the mutants of envelope.py the rest of the
suite let through (`make mutation MODULES=envelope`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spinal.firmware_host.envelope import FIELDS, ActionLimits, narrow
from spinal.firmware_host.rig import EnvelopeError


def rig() -> ActionLimits:
    return ActionLimits(
        ("a", "b", "c"),
        np.array([-1.0, 0.0, 2.0]),
        np.array([1.0, 10.0, 4.0]),
        np.array([0.5, 2.0, 1.0]),
    )


def refusal(envelope: dict, unit: str = "") -> str:
    with pytest.raises(EnvelopeError) as err:
        narrow(rig(), envelope, unit)
    return str(err.value)


def test_fields_are_the_three_limits() -> None:
    assert FIELDS == ("min", "max", "slew_per_tick")


def test_describe_is_each_action_by_name() -> None:
    assert rig().describe() == {
        "a": {"min": -1.0, "max": 1.0, "slew_per_tick": 0.5},
        "b": {"min": 0.0, "max": 10.0, "slew_per_tick": 2.0},
        "c": {"min": 2.0, "max": 4.0, "slew_per_tick": 1.0},
    }
    assert all(type(v) is float for d in rig().describe().values() for v in d.values())


def test_an_empty_envelope_is_the_rig_in_copies() -> None:
    r = rig()
    out = narrow(r, {})
    assert out.names == r.names
    for mine, theirs in ((out.lo, r.lo), (out.hi, r.hi), (out.slew, r.slew)):
        assert mine.tolist() == theirs.tolist()
        assert mine is not theirs


def test_the_rigs_own_limits_are_accepted_and_the_rig_is_not_written() -> None:
    r = rig()
    env = {
        n: {"min": float(r.lo[i]), "max": float(r.hi[i]), "slew_per_tick": float(r.slew[i])}
        for i, n in enumerate(r.names)
    }
    out = narrow(r, env)
    assert out.lo.tolist() == [-1.0, 0.0, 2.0]
    assert out.hi.tolist() == [1.0, 10.0, 4.0]
    assert out.slew.tolist() == [0.5, 2.0, 1.0]
    narrowed = narrow(r, {"b": {"min": 1, "max": 9, "slew_per_tick": 1}})
    assert narrowed.lo.tolist() == [-1.0, 1.0, 2.0]
    assert narrowed.hi.tolist() == [1.0, 9.0, 4.0]
    assert narrowed.slew.tolist() == [0.5, 1.0, 1.0]
    # The rig it was narrowed from is as it was.
    assert r.lo.tolist() == [-1.0, 0.0, 2.0] and r.hi.tolist() == [1.0, 10.0, 4.0]
    assert r.slew.tolist() == [0.5, 2.0, 1.0]


def test_the_wildcard_sets_every_row_and_a_name_overrides_only_its_own() -> None:
    out = narrow(rig(), {"b": {"slew_per_tick": 0.25}, "*": {"slew_per_tick": 0.5}})
    assert out.slew.tolist() == [0.5, 0.25, 0.5]
    # A wildcard that is legal for one row and a widening for another: each row is judged on its own.
    assert refusal({"*": {"max": 3.0}}) == (
        "envelope wider than the rig's limits: a max 3 is above the rig's 1"
    )


def test_every_widening_is_named_with_the_rigs_figure_and_unit() -> None:
    words = refusal(
        {"a": {"min": -1.5, "max": 1.25, "slew_per_tick": 0.75}, "b": {"slew_per_tick": -2}}, "mA"
    )
    assert words == (
        "envelope wider than the rig's limits: "
        "a min -1.5 mA is below the rig's -1 mA; "
        "a max 1.25 mA is above the rig's 1 mA; "
        "a slew_per_tick 0.75 mA is above the rig's 0.5 mA; "
        "b slew_per_tick -2 mA must be positive"
    )
    assert refusal({"c": {"slew_per_tick": 0}}) == (
        "envelope wider than the rig's limits: c slew_per_tick 0 must be positive"
    )
    assert refusal({"c": {"slew_per_tick": 1.5}}) == (
        "envelope wider than the rig's limits: c slew_per_tick 1.5 is above the rig's 1"
    )


def test_an_envelope_with_no_range_names_every_such_action() -> None:
    assert refusal({"a": {"min": 0.5, "max": 0.5}, "c": {"min": 3.5, "max": 2.5}}, "mA") == (
        "envelope makes no sense: a min 0.5 ≥ max 0.5; c min 3.5 ≥ max 2.5"
    )
    # Just inside: a range of one part in a million is a range.
    out = narrow(rig(), {"a": {"min": 0.5, "max": 0.500001}})
    assert out.lo[0] == 0.5 and out.hi[0] == 0.500001


def test_a_name_not_of_the_rig_is_refused_with_the_rigs_actions() -> None:
    assert refusal({"d": {"max": 1.0}}) == (
        "envelope names 'd', not an action of this rig; actions: ['a', 'b', 'c']"
    )
    # Refused before anything about the entry itself is read.
    assert refusal({"d": 5}).startswith("envelope names 'd'")


def test_an_entry_must_be_a_table_of_known_limits() -> None:
    assert refusal({"a": 5.0}) == ("envelope a must be a table of ['min', 'max', 'slew_per_tick'], got 5.0")
    assert refusal({"*": [1, 2]}) == (
        "envelope * must be a table of ['min', 'max', 'slew_per_tick'], got [1, 2]"
    )
    assert refusal({"b": {"max": 5, "zeta": 1, "cap": 2}}) == (
        "envelope b has unknown limits ['cap', 'zeta']; known: ['min', 'max', 'slew_per_tick']"
    )


@pytest.mark.parametrize(
    ("value", "shown"),
    [
        (True, "True"),
        (False, "False"),
        ("3", "'3'"),
        (None, "None"),
        (math.inf, "inf"),
        (-math.inf, "-inf"),
        (math.nan, "nan"),
        ([1.0], "[1.0]"),
    ],
)
def test_a_limit_must_be_a_finite_number(value: object, shown: str) -> None:
    assert refusal({"b": {"max": value}}) == f"envelope b.max = {shown}: must be a finite number"


def test_integers_are_numbers_and_come_back_as_floats() -> None:
    out = narrow(rig(), {"*": {"slew_per_tick": 0.5}, "b": {"min": 3, "max": 7}})
    assert out.lo.tolist() == [-1.0, 3.0, 2.0] and out.hi.tolist() == [1.0, 7.0, 4.0]
    assert out.slew.tolist() == [0.5, 0.5, 0.5]
    assert all(type(v) is float for v in out.describe()["b"].values())
    assert refusal({"*": {"slew_per_tick": 1}}) == (
        "envelope wider than the rig's limits: a slew_per_tick 1 is above the rig's 0.5"
    )


def test_a_name_that_sorts_before_the_wildcard_still_overrides_it() -> None:
    """Names override `"*"` by rule, not by where they sort: "(x)" and "!" sort before "*"."""
    r = ActionLimits(("(x)", "!", "z"), np.zeros(3), np.full(3, 10.0), np.full(3, 2.0))
    out = narrow(
        r, {"(x)": {"max": 3.0}, "!": {"slew_per_tick": 0.5}, "*": {"max": 8.0, "slew_per_tick": 1.0}}
    )
    assert out.hi.tolist() == [3.0, 8.0, 8.0]
    assert out.slew.tolist() == [1.0, 0.5, 1.0]


def test_limits_whose_arrays_do_not_match_the_names_are_an_error_not_a_shorter_table() -> None:
    short = ActionLimits(("a", "b", "c"), np.zeros(2), np.ones(3), np.ones(3))
    with pytest.raises(ValueError, match="zip"):
        short.describe()
    with pytest.raises(ValueError, match="zip"):
        narrow(short, {})
