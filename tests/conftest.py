import sys
from pathlib import Path

import numpy as np
import pytest

import jax  # noqa: E402

# the tests check accuracy in float64 (importing mpsjax no longer turns it on: api.build does,
# for a float64 config; tests that build states by hand need it from the start)
jax.config.update("jax_enable_x64", True)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import mpsjax  # noqa: E402,F401


def lattice(n, d, l0=1.0):
    g = np.stack(np.meshgrid(*[np.arange(n) * l0] * d, indexing="ij"), -1).reshape(-1, d)
    return g - g.mean(0)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
