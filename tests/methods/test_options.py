"""Contract for every declared option of every registered method.

Each declaration yields invalid values (wrong type, out of bounds, not a choice); every
one must be refused with an InputError that names the option and its valid values, and
before any work: the data here are identical samples, which the data checks would refuse
with a DegenerateDataError if they ran first.
"""

from __future__ import annotations

import inspect
import math
from pathlib import Path

import numpy as np
import pytest

import magfit
from magfit.core.errors import InputError
from magfit.methods import registry
from magfit.methods.options import Option, validate

DOCS = Path(__file__).resolve().parents[2] / "docs" / "methods.md"
SAME = np.ones((50, 3))  # degenerate: refused by the data checks, after the options


def _specs():
    return [registry.spec(key) for key in magfit.available_methods()]


def _invalid(opt: Option) -> list:
    bad: list = [[1, 2]]  # a list is never a valid option value
    if opt.kind is bool:
        bad += ["yes", 1]
    elif opt.kind is str:
        bad += [3.0, "not-a-choice-" + opt.name] if opt.choices else [3.0]
    else:
        bad += ["1", True, math.nan, math.inf]
        if opt.low is not None:
            bad.append(opt.low - 1.0)
            if opt.low_open:
                bad.append(opt.low)
        if opt.high is not None:
            bad.append(opt.high + 1.0)
        if opt.kind is int:
            bad.append(1.5)
    if not opt.nullable:
        bad.append(None)
    return bad


CASES = [
    (spec.key, opt.name, value)
    for spec in _specs()
    for opt in spec.options
    for value in _invalid(opt)
]


@pytest.mark.parametrize("method, name, value", CASES)
def test_invalid_values_fail_before_any_work(method, name, value):
    with pytest.raises(InputError, match=f"option '{name}' of method '{method}'"):
        magfit.fit(SAME, method, **{name: value})


@pytest.mark.parametrize("spec", _specs(), ids=lambda s: s.key)
def test_defaults_are_valid_and_written_once(spec):
    assert validate(spec.options, {}, spec.key) == spec.defaults
    params = list(inspect.signature(spec.func).parameters.values())[1:]
    assert [p.name for p in params] == [opt.name for opt in spec.options]
    assert all(p.default is inspect.Parameter.empty for p in params)
    assert not registry.FIT_KEYWORDS.intersection(spec.defaults)


def test_unknown_option_lists_the_valid_names():
    valid = "constraint, loss, max_iter, tol, tuning, weight_threshold"
    with pytest.raises(InputError, match=rf"valid options: {valid}$"):
        magfit.fit(SAME, "robust-quadric", bogus=1)


def test_choice_error_lists_the_choices():
    with pytest.raises(InputError, match="one of tukey, huber, got 'l2'"):
        magfit.fit(SAME, "robust-quadric", loss="l2")


def test_options_mapping_and_keywords_cannot_both_name_an_option():
    with pytest.raises(InputError, match="given both"):
        magfit.fit(SAME, "quadric", options={"precondition": True}, precondition=False)


def test_registration_refuses_a_default_in_the_signature():
    def bad(problem, *, flag: bool = True):
        raise AssertionError("never called")

    with pytest.raises(RuntimeError, match="defaults belong in the declarations"):
        registry.register("test-bad", summary="x", options=(Option("flag", True, bool, "f"),))(bad)


def test_registration_refuses_an_option_named_like_a_fit_keyword():
    def bad(problem, *, align: bool):
        raise AssertionError("never called")

    with pytest.raises(RuntimeError, match="keyword of fit"):
        registry.register("test-bad2", summary="x", options=(Option("align", True, bool, "a"),))(
            bad
        )


def test_docs_option_tables_are_generated_from_the_declarations():
    text = DOCS.read_text(encoding="utf-8")
    assert registry.option_tables() in text, "regenerate: python tools/gen_methods_doc.py"


def test_fit_align_false_is_honoured_by_auto():
    from helpers import inertial_data

    d = inertial_data(1500, noise=1.0, seed=3)
    default = magfit.fit(d["mag"], "auto", acc=d["acc"])
    off = magfit.fit(d["mag"], "auto", acc=d["acc"], align=False)
    assert default.frame == "aligned"  # the data determine the rotation: auto aligns
    assert off.frame != "aligned" and "align" not in off.options
    assert off.options == {"robust": True}
