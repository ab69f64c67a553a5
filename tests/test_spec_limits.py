"""The spec parser refuses what it cannot compile (depth, length, size) with a SpecError naming the limit."""

from __future__ import annotations

import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lsts_jax.spec import MAX_DEPTH, MAX_EDGES, MAX_POSITIONS, MAX_TEXT, SpecError, parse_spec


def nested(depth: int, inner: str = "a") -> str:
    return "(" * depth + inner + ")" * depth


def test_depth_at_the_limit_parses_and_beyond_is_refused():
    assert parse_spec(nested(MAX_DEPTH)).num_edges == 1
    with pytest.raises(SpecError, match=rf"nested deeper than {MAX_DEPTH} levels \(MAX_DEPTH\)") as e:
        parse_spec(nested(MAX_DEPTH + 1))
    assert e.value.position == MAX_DEPTH


@pytest.mark.parametrize("text", [
    "(" * 5000,  # unclosed
    "(" * 4000 + "a" + ")" * 4000,
    "a ; " + "(b | " * 3000 + "c" + ")" * 3000,
    "a & X " + "(b & X " * 3000 + "(c)" + ")" * 3000,
    "a ensuring " + "(" * 5000 + "!lava" + ")" * 5000,
    "G " + "(" * 3000 + "!lava" + ")" * 3000 + " & a",
])
def test_deep_nesting_is_a_spec_error_not_a_recursion_error(text):
    with pytest.raises(SpecError) as e:
        parse_spec(text)
    assert "MAX_DEPTH" in str(e.value) or "MAX_TEXT" in str(e.value)


def test_deep_nesting_refused_even_near_the_recursion_limit():
    """The depth limit leaves room for the caller's own frames: parse at the limit from a deep stack."""
    def recurse(n):
        return recurse(n - 1) if n else parse_spec(nested(MAX_DEPTH))

    depth_now = len(__import__("inspect").stack(0))
    assert recurse(max(0, sys.getrecursionlimit() - depth_now - 8 * MAX_DEPTH - 50)).num_edges == 1


def test_text_longer_than_the_limit():
    text = " ; ".join(["a"] * (MAX_TEXT // 4 + 1))
    assert len(text) > MAX_TEXT
    with pytest.raises(SpecError, match=rf"longer than {MAX_TEXT} characters \(MAX_TEXT\)"):
        parse_spec(text)


def test_too_many_positions():
    ok = " ; ".join(f"p{i}" for i in range(MAX_POSITIONS))
    assert parse_spec(ok).num_nodes == MAX_POSITIONS + 1
    bad = ok + " ; extra"
    with pytest.raises(SpecError, match=rf"more than {MAX_POSITIONS} steps \(MAX_POSITIONS\)") as e:
        parse_spec(bad)
    assert e.value.position == bad.index("extra")


def test_too_many_edges():
    """Two choices of 40 atoms in sequence: 80 positions but 40 + 40 * 40 edges."""
    a = " | ".join(f"a{i}" for i in range(40))
    b = " | ".join(f"b{i}" for i in range(40))
    assert 40 + 40 * 40 > MAX_EDGES
    with pytest.raises(SpecError, match=rf"1640 edges, more than {MAX_EDGES} \(MAX_EDGES\)"):
        parse_spec(f"({a}) ; ({b})")
    with pytest.raises(SpecError, match=r"MAX_EDGES"):
        parse_spec(f"({a}) ; ({b})", minimise=False)


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet="ab!&;|() XG", max_size=300))
def test_any_text_parses_or_raises_spec_error(text):
    try:
        parse_spec(text)
    except SpecError:
        pass


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 400), st.sampled_from(["a", "a ; b", "!a & b", "a | (b ; c)"]),
       st.sampled_from([("(", ")", 1), ("(a ; ", ")", 1), ("(a | ", ")", 1), ("a & X (", ")", 1),
                        ("(a & X (", "))", 2)]))
def test_generated_deep_specs_never_overflow(depth, inner, wrap):
    """Valid specs nested ``depth`` times (each wrapper opens ``levels`` parentheses; the appendix form needs
    its ``X (...)``) parse up to MAX_DEPTH levels and are refused by name beyond it, never a RecursionError."""
    opener, closer, levels = wrap
    text = opener * depth + inner + closer * depth
    nesting = depth * levels + ("(" in inner)  # the inner spec's own parentheses nest one level more
    try:
        g = parse_spec(text)
    except SpecError as e:
        assert nesting > MAX_DEPTH and "MAX_DEPTH" in str(e)
    else:
        assert nesting <= MAX_DEPTH and g.num_edges >= 1
