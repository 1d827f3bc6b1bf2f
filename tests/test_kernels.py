import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpsjax import kernels


@pytest.mark.parametrize("k", [kernels.ORIGINAL, kernels.BSPLINE])
def test_kernels_finite_at_zero_and_vanish_outside(k):
    re = 2.1
    r = jnp.asarray([0.0, 1e-300, 1e-8, 0.5, re * 0.999, re, 3.0])
    for f in (k.w, k.dw, k.d2w):
        v = np.asarray(f(r, re))
        assert np.all(np.isfinite(v)), (k.name, f)
        assert v[-1] == 0.0 and v[-2] == 0.0
    # gradient of w wrt r is finite for coincident particles
    g = jax.grad(lambda r: k.w(r, re))(0.0)
    assert np.isfinite(float(g))


def test_bspline_is_eq16_and_continuous():
    re = 2.0
    q = np.array([0.0, 0.25, 0.5 - 1e-12, 0.5, 0.75, 1.0 - 1e-12])
    w = np.asarray(kernels.BSPLINE.w(jnp.asarray(q * re), re))
    # eq. 16 times pi re^3 / 8
    ref = np.where(q < 0.5, 1 - 6 * q**2 + 6 * q**3, 0.25 * (2 - 2 * q) ** 3)
    np.testing.assert_allclose(w, ref, atol=1e-10)
    assert w[0] == 1.0
    # derivatives agree with autodiff of w
    for qq in (0.1, 0.3, 0.6, 0.9):
        r = qq * re
        np.testing.assert_allclose(float(kernels.BSPLINE.dw(r, re)),
                                   float(jax.grad(kernels.BSPLINE.w)(r, re)), rtol=1e-10)
        np.testing.assert_allclose(float(kernels.BSPLINE.d2w(r, re)),
                                   float(jax.grad(jax.grad(kernels.BSPLINE.w))(r, re)), rtol=1e-10)


def test_original_kernel_eq3():
    re = 2.1
    for r in (0.3, 1.0, 2.0):
        assert float(kernels.ORIGINAL.w(r, re)) == pytest.approx(re / r - 1)
        assert float(kernels.ORIGINAL.dw(r, re)) == pytest.approx(float(jax.grad(kernels.ORIGINAL.w)(r, re)))
        assert float(kernels.ORIGINAL.d2w(r, re)) == pytest.approx(2 * re / r**3)
