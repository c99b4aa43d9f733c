"""Fixtures shared by the test-suite."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture
def graph():
    """An in-process Zenoh router on a free loopback port; `graph.session()` gives clients,
    `graph.start(node)` runs a service node on its own session. Everything is closed afterwards."""
    from shared.testing import LocalGraph

    g = LocalGraph()
    try:
        yield g
    finally:
        g.close()
