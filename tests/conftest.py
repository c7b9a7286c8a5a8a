"""Shared test configuration: the ``requires_cc`` marker.

Tests of the native code (kernels, the native sample) need native libraries: a C
compiler, or libraries for this CPU already in the kernel cache. Without them the
library falls back to the CasADi VM, and these tests skip with the reason; every other
test runs (CI runs the suite once that way, with no compiler on the PATH).
"""

from __future__ import annotations

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    marked = [it for it in items if it.get_closest_marker("requires_cc")]
    if not marked:
        return
    from roboat.ocp.build import native_available

    if native_available():
        return
    skip = pytest.mark.skip(reason="needs native libraries: no C compiler on the PATH and no "
                                   "cached library for this CPU (the CasADi VM path is tested)")
    for it in marked:
        it.add_marker(skip)
