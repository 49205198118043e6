"""Neighbour search: complete against brute force, canonical order independent of layout."""

import numpy as np
import pytest

from parsph.kernels import SUPPORT
from parsph.neighbours import build_cells, neighbour_list


def brute(x, l):
    out = []
    for i in range(len(x)):
        r = np.sqrt(np.sum((x - x[i]) ** 2, axis=1))
        rc = SUPPORT * 0.5 * (l + l[i])
        out.append(set(np.flatnonzero((r < rc) & (np.arange(len(x)) != i))))
    return out


@pytest.mark.parametrize("dim", [1, 2])
def test_complete_and_canonical(dim, rng):
    n = 400
    x = rng.uniform(0, 3, size=(n, dim))
    l = rng.uniform(0.05, 0.12, size=n)
    gid = rng.permutation(n).astype(np.int64) * 7
    origin = np.zeros(dim)
    cells = build_cells(x, gid, origin, SUPPORT * l.max())
    start, nbr = neighbour_list(x, l, x, l, cells)
    ref = brute(x, l)
    for i in range(n):
        got = nbr[start[i] : start[i + 1]]
        assert set(got) == ref[i]
        assert len(got) == len(ref[i])
    # shuffle the arrays: every target sees the same neighbours (by gid) in the same order
    p = rng.permutation(n)
    cells2 = build_cells(x[p], gid[p], origin, SUPPORT * l.max())
    start2, nbr2 = neighbour_list(x[p], l[p], x[p], l[p], cells2)
    pos = {g: k for k, g in enumerate(gid[p])}
    for i in range(n):
        k = pos[gid[i]]
        assert list(gid[nbr[start[i] : start[i + 1]]]) == list(
            gid[p][nbr2[start2[k] : start2[k + 1]]]
        )


def test_capacity_grows():
    from parsph.neighbours import NeighbourSearch

    x = np.linspace(0, 1, 200)[:, None]
    l = np.full(200, 0.2)
    cells = build_cells(x, np.arange(200), np.zeros(1), SUPPORT * 0.2)
    search = NeighbourSearch(capacity=2)
    start, nbr = search(x, l, x, l, cells)
    assert search.capacity > 2
    assert start[-1] == sum(len(s) for s in brute(x, l))
