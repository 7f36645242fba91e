"""fork_map: every item once, results as the plain map gives them, errors and deaths reported."""

import os

import pytest

from gisvis.procs import fork_map


def _square(x, offset):
    return x * x + offset


def _fail_on_seven(x):
    if x == 7:
        raise ValueError("seven is bad")
    return x


def _die_on_three(x):
    if x == 3:
        os._exit(9)  # killed: no result, no exception
    return x


@pytest.mark.parametrize("start_method", ["fork", "spawn"])
@pytest.mark.parametrize("n", [1, 2, 5])
def test_results_equal_the_plain_map(n, start_method):
    items = list(range(11))
    got = dict(fork_map(_square, items, n, args=(3,), start_method=start_method))
    assert got == {i: _square(x, 3) for i, x in enumerate(items)}   # each index exactly once


def test_a_child_exception_is_raised_in_the_parent():
    with pytest.raises(ValueError, match="seven is bad"):
        list(fork_map(_fail_on_seven, range(10), 2))


def test_a_child_that_dies_is_named():
    with pytest.raises(RuntimeError, match="a tile worker process died"):
        list(fork_map(_die_on_three, range(6), 2, what="tile worker"))
