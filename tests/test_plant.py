"""The plant (10) and coil force (9) against the paper's numbers and an independent integrator."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from maglev_hil.plant import (
    PlantParams,
    advance,
    coil_force,
    gap,
    hold_input,
    input_gain,
    input_gain_at,
    rhs,
)

P = PlantParams()


def test_table_i_derived_constants():
    # NOTES.md: l = 804.19 (12), u* = 0.01219
    assert input_gain(P) == pytest.approx(804.19, abs=0.01)
    assert hold_input(P) == pytest.approx(0.01219, abs=1e-5)
    # at the hold input the coil force carries the weight exactly
    assert coil_force(0.0, hold_input(P), P) == pytest.approx(P.m_kg * P.g0_mps2, rel=1e-12)
    x1d, x2d = rhs(0.0, 0.0, hold_input(P), P)
    assert x1d == 0.0 and abs(x2d) < 1e-12


@pytest.mark.parametrize("sign, stable", [("paper", True), ("attracting", False)])
def test_gap_sign_sets_open_loop_stiffness(sign, stable):
    p = PlantParams(gap_sign=sign)
    us, h = hold_input(p), 1e-7
    stiffness = (rhs(h, 0.0, us, p)[1] - rhs(-h, 0.0, us, p)[1]) / (2 * h)
    # NOTES.md: about -1482 s^-2 for the sign printed in (10), the mirror image for the other
    assert stiffness == pytest.approx(-1482.0 if stable else 1482.0, rel=2e-3)
    assert gap(0.0, p) == pytest.approx(P.b_m - P.xi_star_m)


def test_functions_work_on_arrays_like_floats():
    x1 = np.array([-5e-3, 0.0, 2e-3])
    np.testing.assert_array_equal(input_gain_at(x1, P), [input_gain_at(float(v), P) for v in x1])
    a1, a2 = advance(x1, 0 * x1, 0.5, 1e-3, P)
    for i, v in enumerate(x1):
        s1, s2 = advance(float(v), 0.0, 0.5, 1e-3, P)
        assert a1[i] == s1 and a2[i] == s2


def test_rk4_advance_matches_a_tight_adaptive_solver():
    x0, u, dt = (-5e-3, 0.02), 1.5, 1e-3

    def f(_t, x):
        return rhs(x[0], x[1], u, P)

    ref = solve_ivp(f, (0.0, dt), x0, method="DOP853", rtol=1e-13, atol=1e-18).y[:, -1]
    # a harsh case: 1.5 V at -5 mm accelerates at ~2800 m/s^2 while the gain changes as d^-4
    errors = [abs(advance(*x0, u, dt, P, substeps=s)[0] - ref[0]) for s in (4, 8, 16)]
    assert errors[2] < 1e-10
    # fourth order: halving the step divides the error by about 16
    assert 12.0 < errors[0] / errors[1] < 20.0
    assert 12.0 < errors[1] / errors[2] < 20.0
