"""A layer's GWR edges as arrays: row `a` of `nbr` holds the slots joined to slot `a` in its
first `deg[a]` entries, and the same entries of `age` their ages. Every edge is stored in both of
its rows with the same age. The order within a row means nothing (removal moves the row's last
entry into the gap).

The functions are plain Python over NumPy arrays: the NumPy engine calls them as they are, and
`_kernels` compiles the very same functions with numba for the compiled step, so there is one
definition of each edge operation. A row has room for `nbr.shape[1]` entries; the caller keeps at
least one free entry in every row a step may add to (`IRKM._ensure_degree`).
"""

from __future__ import annotations

try:  # compiled when numba is there, so that the compiled step can call them
    from numba import njit as _njit

    _jit = _njit(cache=True)
except ImportError:  # the NumPy engine works without numba
    def _jit(f):
        return f


@_jit
def find(nbr, deg, a, b):
    """Index of b in row a, or -1."""
    for i in range(deg[a]):
        if nbr[a, i] == b:
            return i
    return -1


@_jit
def _set(nbr, age, deg, a, b, value):
    i = find(nbr, deg, a, b)
    if i < 0:
        i = deg[a]
        if i >= nbr.shape[1]:  # the caller widens the arrays first (IRKM._keep_room)
            raise IndexError("an edge row is full")
        nbr[a, i] = b
        deg[a] = i + 1
    age[a, i] = value


@_jit
def _drop(nbr, age, deg, a, b):
    i = find(nbr, deg, a, b)
    if i >= 0:
        last = deg[a] - 1
        nbr[a, i] = nbr[a, last]
        age[a, i] = age[a, last]
        nbr[a, last] = -1
        age[a, last] = 0
        deg[a] = last


@_jit
def connect(nbr, age, deg, a, b):
    """Create the edge a-b, or reset its age to 0."""
    _set(nbr, age, deg, a, b, 0)
    _set(nbr, age, deg, b, a, 0)


@_jit
def disconnect(nbr, age, deg, a, b):
    """Remove the edge a-b if there is one."""
    _drop(nbr, age, deg, a, b)
    _drop(nbr, age, deg, b, a)


@_jit
def age_row(nbr, age, deg, a, a_max):
    """Age every edge of slot a by one (in both rows); True if one is now older than a_max."""
    stale = False
    for i in range(deg[a]):
        v = age[a, i] + 1
        age[a, i] = v
        b = nbr[a, i]
        age[b, find(nbr, deg, b, a)] = v
        if v > a_max:
            stale = True
    return stale


@_jit
def drop_old(nbr, age, deg, a, a_max):
    """Remove the edges of slot a older than a_max."""
    i = 0
    while i < deg[a]:
        if age[a, i] > a_max:
            disconnect(nbr, age, deg, a, nbr[a, i])  # moves the row's last entry to i
        else:
            i += 1


@_jit
def has(nbr, deg, a, b):
    return find(nbr, deg, a, b) >= 0
