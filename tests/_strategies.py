"""Hypothesis strategies shared by the tests."""

from hypothesis import strategies as st


@st.composite
def polyominoes(draw, max_cells: int = 6, shuffle: bool = False) -> list[tuple[int, int]]:
    """A random edge-connected set of 1..max_cells latch-grid cells.

    With ``shuffle`` the set is also translated by a random offset and put in random order
    (the platform's properties must not depend on either).
    """
    n = draw(st.integers(1, max_cells))
    cells = [(0, 0)]
    while len(cells) < n:
        frontier = sorted({(i + di, j + dj) for i, j in cells
                           for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))} - set(cells))
        cells.append(draw(st.sampled_from(frontier)))
    if shuffle:
        oi, oj = draw(st.integers(-5, 5)), draw(st.integers(-5, 5))
        cells = [(i + oi, j + oj) for i, j in cells]
        perm = draw(st.permutations(range(len(cells))))
        cells = [cells[k] for k in perm]
    return cells
