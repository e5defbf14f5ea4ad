"""The half-car model against independent references: the paper's printed matrices, a symbolic
Lagrangian derivation, physics (equilibrium, energy decay, modal frequencies) and solve_ivp."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from ridelog.recorder.roads import bump_profile
from ridelog.recorder.simulation import TruthSimulator
from ridelog.vehicle import HalfCarModel, VehicleParameters, modal_analysis

P = VehicleParameters()
MODEL = HalfCarModel(P)


def printed_A_B(p: VehicleParameters) -> tuple[np.ndarray, np.ndarray]:
    """Eqs (23) and (24) typed in from the paper, entry by entry."""
    Kf, Kr, Cf, Cr, WA, WB, MB, I = p.K_f, p.K_r, p.C_f, p.C_r, p.W_A, p.W_B, p.M_B, p.I_yy
    A = np.array([
        [0, 1, 0, 0, 0],
        [-(Kf + Kr) / MB, -(Cf + Cr) / MB, -(Kf * WA - Kr * WB) / MB, -(Cf * WA - Cr * WB) / MB, 0],
        [0, 0, 0, 1, 0],
        [-(Kf * WA - Kr * WB) / I, -(Cf * WA - Cr * WB) / I, -(Kf * WA**2 + Kr * WB**2) / I,
         -(Cf * WA**2 + Cr * WB**2) / I, 0],
        [0, 0, 0, 0, 0],
    ])
    B = np.array([
        [0, 0, 0, 0],
        [Kf / MB, Cf / MB, Kr / MB, Cr / MB],
        [0, 0, 0, 0],
        [Kf * WA / I, Cf * WA / I, -Kr * WB / I, -Cr * WB / I],
        [0, 0, 0, 0],
    ])
    return A, B


@pytest.mark.parametrize("scale", [{}, {"K_f": 0.5, "C_r": 1.5}, {"W_A": 0.75, "I_yy": 1.25, "M_B": 0.5}])
def test_body_matrices_equal_printed_eqs_23_24(scale):
    p = P.scaled(**scale)
    A, B = HalfCarModel(p).body_matrices
    A_ref, B_ref = printed_A_B(p)
    for (i, j), ref in np.ndenumerate(A_ref):
        assert A[i, j] == pytest.approx(ref, rel=1e-12, abs=1e-12), f"A[{i + 1},{j + 1}]"
    for (i, j), ref in np.ndenumerate(B_ref):
        assert B[i, j] == pytest.approx(ref, rel=1e-12, abs=1e-12), f"B[{i + 1},{j + 1}]"


def test_matrices_equal_symbolic_lagrange_equations():
    """Derive eq (4) symbolically from the nonlinear energies (8)-(15), linearise at rest, compare."""
    t = sp.symbols("t")
    x1, x2, xc, th = (sp.Function(n)(t) for n in ("x1", "x2", "xc", "th"))
    x01, x02 = sp.symbols("x01 x02")
    q = [x1, x2, xc, th]
    T = sp.Rational(1, 2) * (P.M_B * xc.diff(t) ** 2 + P.I_yy * th.diff(t) ** 2
                             + P.M_wf * x1.diff(t) ** 2 + P.M_wr * x2.diff(t) ** 2)
    d1, d3 = x1 - x01, x2 - x02
    d2 = xc + P.W_A * sp.sin(th) - x1
    d4 = xc - P.W_B * sp.sin(th) - x2
    U = sp.Rational(1, 2) * (P.K_f * d2**2 + P.K_r * d4**2 + P.K_T * d1**2 + P.K_T * d3**2)
    D = sp.Rational(1, 2) * (P.C_f * d2.diff(t) ** 2 + P.C_r * d4.diff(t) ** 2)
    qs = sp.symbols("q0:4")
    vs = sp.symbols("v0:4")
    accs = sp.symbols("a0:4")
    subs = {}
    for i in range(4):
        subs[q[i].diff(t, 2)] = accs[i]
        subs[q[i].diff(t)] = vs[i]
    eqs = []
    for qi in q:
        e = (T.diff(qi.diff(t)).diff(t) - T.diff(qi) + U.diff(qi) + D.diff(qi.diff(t)))
        e = e.subs(subs).subs({q[i]: qs[i] for i in range(4)})
        eqs.append(e)
    zero = {s: 0 for s in (*qs, *vs, *accs, x01, x02)}
    def jac(syms):
        return np.array([[float(sp.diff(e, s).subs(zero)) for s in syms] for e in eqs])

    np.testing.assert_allclose(jac(accs), MODEL.mass_matrix, rtol=1e-12)
    np.testing.assert_allclose(jac(vs), MODEL.damping_matrix, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(jac(qs), MODEL.stiffness_matrix, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(-jac((x01, x02)), MODEL.road_input_matrix, rtol=1e-12, atol=1e-9)


def _simulate(s0: np.ndarray, road: np.ndarray, dt: float = 1e-3) -> np.ndarray:
    sim = TruthSimulator(MODEL, dt)
    rest, _ = sim.step_block(sim.to_modal(s0), road[0], road[1:])
    return np.vstack((s0, rest))


def test_equilibrium_stays_put():
    states = _simulate(np.zeros(8), np.zeros((5000, 2)))
    assert np.abs(states).max() == 0.0
    # at rest on a raised road: the static deflection is an equilibrium too
    x0 = np.array([0.05, -0.02])
    s0 = np.zeros(8)
    s0[0::2] = MODEL.static_deflection(x0)
    states = _simulate(s0, np.tile(x0, (5000, 1)))
    np.testing.assert_allclose(states, np.tile(s0, (5000, 1)), atol=1e-12)
    assert s0[0] == pytest.approx(0.05, abs=1e-12) and s0[2] == pytest.approx(-0.02, abs=1e-12)


def test_free_response_loses_energy():
    s0 = np.array([0.01, 0.0, -0.01, 0.2, 0.03, 0.0, 0.02, -0.1])
    states = _simulate(s0, np.zeros((8000, 2)))
    energy = MODEL.energy(states)
    assert np.all(np.diff(energy) <= 1e-12 * energy[0])  # dE/dt = -2D <= 0
    assert energy[-1] < 1e-3 * energy[0]


@pytest.mark.slow
def test_truth_matches_solve_ivp_on_the_bump():
    """Exact FOH stepping converges to a tight solve_ivp solution at second order in dt; at the
    default 1 kHz the largest error is below 5e-4 of each state's range (the bump's kinks fall
    between samples)."""
    v, L = 1.345, P.wheelbase
    def road(tt):
        return np.array([bump_profile(v * tt, 0.1, 0.2, 1.345), bump_profile(v * tt - L, 0.1, 0.2, 1.345)])

    A, B = MODEL.full_state_space
    t_ref = np.arange(0, 6.0, 0.01)
    ref = solve_ivp(lambda tt, s: A @ s + B @ road(tt), (0, t_ref[-1]), np.zeros(8), t_eval=t_ref,
                    rtol=1e-12, atol=1e-14, max_step=5e-4, method="DOP853").y.T
    errors = {}
    for dt in (1e-3, 5e-4):
        t = np.arange(0, 6.0 + dt / 2, dt)
        ours = _simulate(np.zeros(8), road(t).T, dt)[np.round(t_ref / dt).astype(int)]
        errors[dt] = (np.abs(ours - ref).max(axis=0) / np.abs(ref).max(axis=0)).max()
    assert errors[1e-3] < 5e-4, errors
    assert errors[1e-3] / errors[5e-4] > 3.0, errors  # second order: ~4x per halving


def test_modal_frequencies_match_fft_of_free_response():
    modes = modal_analysis(MODEL)
    assert [m.name for m in modes] == ["bounce", "pitch", "rear wheel hop", "front wheel hop"]
    dt, n = 1e-3, 2**16
    for mode in modes:
        # excite mostly this mode: start along its (real part of) eigenvector
        A, _ = MODEL.full_state_space
        lam, vec = np.linalg.eig(A)
        k = np.argmin(np.abs(lam.imag / (2 * np.pi) - mode.damped_frequency_hz))
        s0 = np.real(vec[:, k]) / np.abs(vec[:, k]).max()
        states = _simulate(s0, np.zeros((n, 2)), dt)
        coordinate = int(np.argmax(mode.shape)) * 2
        spectrum = np.abs(np.fft.rfft(states[:, coordinate] * np.hanning(n)))
        freqs = np.fft.rfftfreq(n, dt)
        peak = freqs[np.argmax(spectrum[1:]) + 1]
        assert peak == pytest.approx(mode.damped_frequency_hz, abs=2 * (1 / (n * dt)))


def test_modes_are_physical():
    modes = {m.name: m for m in modal_analysis(MODEL)}
    # wheel hop near the uncoupled sqrt((K_T + K_f) / M_wf) / 2π
    assert modes["front wheel hop"].natural_frequency_hz == pytest.approx(
        np.sqrt((P.K_T + P.K_f) / P.M_wf) / (2 * np.pi), rel=0.02)
    assert modes["rear wheel hop"].natural_frequency_hz == pytest.approx(
        np.sqrt((P.K_T + P.K_r) / P.M_wr) / (2 * np.pi), rel=0.02)
    assert all(0 < m.damping_ratio < 1 for m in modes.values())
    assert 0.3 < modes["bounce"].natural_frequency_hz < 2.0


def test_scaled_W_A_keeps_wheelbase():
    p = P.scaled(W_A=0.5)
    assert p.W_A == pytest.approx(0.6765) and p.wheelbase == pytest.approx(P.wheelbase)
