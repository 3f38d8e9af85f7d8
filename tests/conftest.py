"""Shared test helpers: on-group finite differences and random samples."""

from __future__ import annotations

import numpy as np
import pytest

from pinflex import lie


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def random_twists(rng: np.random.Generator, n: int, angle_max: float = 3.0) -> np.ndarray:
    """Twists with translations ~N(0,1) and rotation angles uniform in [0, angle_max]."""
    x = rng.normal(size=(n, 6))
    ang = rng.uniform(0.0, angle_max, size=n)
    x[:, 3:] *= (ang / np.linalg.norm(x[:, 3:], axis=1))[:, None]
    return x


def central_difference(f, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Jacobian of ``f: R^n -> R^m`` by central differences, shape ``(m, n)``."""
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = eps
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * eps))
    return np.stack(cols, axis=-1)


def group_difference(pose_fn, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Body (right) tangent map of a pose-valued map: ``Log(G(x)^-1 G(x + e dx)) / e`` by central
    differences on the group, shape ``(6, n)``."""
    x = np.asarray(x, dtype=float)
    G0inv = lie.inverse(pose_fn(x))
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = eps
        plus = lie.log(G0inv @ pose_fn(x + e))
        minus = lie.log(G0inv @ pose_fn(x - e))
        cols.append((plus - minus) / (2 * eps))
    return np.stack(cols, axis=-1)


@pytest.fixture(autouse=True, scope="session")
def _route_cache(tmp_path_factory):
    """Tests keep built reduction routes in their own folder, never in the user's cache."""
    import os

    old = os.environ.get("PINFLEX_CACHE_DIR")
    os.environ["PINFLEX_CACHE_DIR"] = str(tmp_path_factory.mktemp("pinflex_cache"))
    yield
    if old is None:
        os.environ.pop("PINFLEX_CACHE_DIR", None)
    else:
        os.environ["PINFLEX_CACHE_DIR"] = old
