"""Shared fixtures. Taichi is initialised here (per test module), never at import."""

import pytest

import taichi_vehicle as tv


@pytest.fixture(scope="module")
def f64():
    """Taichi on the CPU with float64 (physics checks)."""
    tv.init(arch="cpu", fp=64)
    yield


def scene(name, **overrides):
    """A bundled scene with dotted overrides given as keyword arguments (a__b -> a.b)."""
    return tv.load_scene(name, {k.replace("__", "."): v for k, v in overrides.items()})
