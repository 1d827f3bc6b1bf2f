"""Exact solutions used by tests, probes and reports."""
from __future__ import annotations

import numpy as np


def elliptical_drop(t, radius=1.0, strain_rate=100.0, steps=20000):
    """Semi-axes (a, b) of Monaghan's (1994) elliptical drop at time t: a' = A a, b' = -A b,
    A' = A^2 (b^2 - a^2)/(a^2 + b^2), a(0) = b(0) = R (classical RK4)."""
    def f(y):
        a, b, A = y
        return np.array([A * a, -A * b, A * A * (b * b - a * a) / (a * a + b * b)])

    y = np.array([radius, radius, strain_rate], float)
    h = t / steps
    for _ in range(steps):
        k1 = f(y); k2 = f(y + h / 2 * k1); k3 = f(y + h / 2 * k2); k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return float(y[0]), float(y[1])


def swirl_initial_pressure(x, y, length, omega, density, terms=200):
    """Initial pressure of the swirling square (method notes): solves lap p = 2 rho omega^2 in the
    square with p = 0 on its boundary (double sine series over odd m, n)."""
    X, Y = np.asarray(x) + length / 2, np.asarray(y) + length / 2
    p = np.zeros(np.broadcast(X, Y).shape)
    for m in range(1, terms, 2):
        for n in range(1, terms, 2):
            km, kn = m * np.pi / length, n * np.pi / length
            p += np.sin(km * X) * np.sin(kn * Y) / (m * n * np.pi**2 * (km**2 + kn**2))
    return -32 * density * omega**2 * p
