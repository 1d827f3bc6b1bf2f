import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import mpsjax  # noqa: E402,F401  (enables float64)


def lattice(n, d, l0=1.0):
    g = np.stack(np.meshgrid(*[np.arange(n) * l0] * d, indexing="ij"), -1).reshape(-1, d)
    return g - g.mean(0)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
