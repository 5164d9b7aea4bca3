import math

import numpy as np
import pytest

from beadpress.engine.contact import Hertz, hertz
from beadpress.engine.observables import evaluate


def test_constants_are_yades():
    m = Hertz()
    # YADE's probed kno and kso for these beads (validation/yade_reference/yade_algorithm.md)
    assert m.k == pytest.approx(51802694.59242106, rel=1e-13)
    assert m.kso == pytest.approx(63991563.90828484, rel=1e-13)
    assert m.mass == pytest.approx(0.01089085453, rel=1e-9)  # 2600 kg/m^3 x 4.1887902e-6 m^3, by hand


@pytest.mark.parametrize("delta", [1e-7, 1e-5, 3e-4, 2e-3])
def test_scalar_law_force_energy_stiffness(delta):
    k = Hertz().k
    f, u, kn = hertz(delta, k)  # the force itself: against Johnson's two-sphere law below
    h = delta * 1e-5  # F = dU/d(delta) and kn = dF/d(delta), central differences
    assert (hertz(delta + h, k)[1] - hertz(delta - h, k)[1]) / (2 * h) == pytest.approx(f, rel=1e-8)
    assert (hertz(delta + h, k)[0] - hertz(delta - h, k)[0]) / (2 * h) == pytest.approx(kn, rel=1e-8)


@pytest.mark.parametrize("delta_over_R", [1e-3, 1e-2, 5e-2])
def test_two_beads_in_a_large_cell(delta_over_R):
    m = Hertz()
    R = m.radius
    box = np.full(3, 10 * R)
    d = np.array([1.0, 2.0, -0.5])
    d /= np.linalg.norm(d)
    r = 2 * R - delta_over_R * R
    x = np.array([[0.3, 0.3, 0.5], [0.3, 0.3, 0.5]]) * box
    x[1] += r * d
    fp = evaluate(box, x / box, R, m.k, m.kso)
    F = m.k * (delta_over_R * R) ** 1.5
    assert fp.contacts == 1
    np.testing.assert_allclose(fp.forces[1], F * d, rtol=1e-12)
    np.testing.assert_allclose(fp.forces[0], -F * d, rtol=1e-12)
    assert fp.energy == pytest.approx(0.4 * m.k * (delta_over_R * R) ** 2.5, rel=1e-12)
    np.testing.assert_allclose(fp.virial, -F * r * np.outer(d, d), rtol=1e-12, atol=1e-12 * F * r)
    # F = -dU/dr: move bead 1 along d
    h = 1e-9
    e = [evaluate(box, (x + np.array([[0, 0, 0], s * h * d])) / box, R, m.k).energy for s in (1, -1)]
    assert -(e[0] - e[1]) / (2 * h) == pytest.approx(F, rel=1e-5)


def test_no_force_when_apart_or_just_touching():
    m = Hertz()
    R = m.radius
    box = np.full(3, 10 * R)
    x = np.array([[0.0, 0.0, 0.0], [2 * R, 0.0, 0.0]]) + 3 * R
    fp = evaluate(box, x / box, R, m.k)
    assert fp.contacts == 0 and fp.energy == 0.0 and not fp.forces.any()


def _johnson_force(delta, young=1e9, poisson=0.3, radius=0.01):
    """Two identical elastic spheres (Johnson, Contact Mechanics, eq. 4.22): 1/E* = 2 (1 - nu^2) / Y,
    1/R* = 2 / R, F = 4/3 E* sqrt(R*) delta^(3/2) -- written from the reduced modulus and radius, not from k."""
    e_star = 1.0 / (2.0 * (1.0 - poisson**2) / young)
    r_star = 1.0 / (2.0 / radius)
    return 4.0 / 3.0 * e_star * math.sqrt(r_star) * delta**1.5


@pytest.mark.parametrize("delta", [1e-8, 1e-6, 2.5e-4, 1e-3])
def test_law_object_against_johnson(delta):
    from scipy.integrate import quad

    from beadpress.engine.contact import HERTZ

    m = Hertz()
    assert m.law is HERTZ
    f = HERTZ.force(delta, m.k)
    assert f == pytest.approx(_johnson_force(delta), rel=1e-13)
    assert m.force(delta) == f and m.force(-delta) == 0.0
    # U is the work of F from contact (quadrature), kn the slope of F (central difference of the law's force)
    assert HERTZ.energy(delta, m.k) == pytest.approx(quad(_johnson_force, 0.0, delta, epsabs=0)[0], rel=1e-10)
    h = delta * 1e-4
    slope = (_johnson_force(delta + h) - _johnson_force(delta - h)) / (2 * h)
    assert HERTZ.stiffness(delta, m.k) == pytest.approx(slope, rel=1e-7)
    assert m.overlap(f) == pytest.approx(delta, rel=1e-12)
    # the fused form the pair loop inlines gives the same three numbers, bit for bit
    assert HERTZ.pair(delta, m.k) == (f, HERTZ.energy(delta, m.k), HERTZ.stiffness(delta, m.k))
    assert HERTZ.pair(0.0, m.k) == (0.0, 0.0, 0.0)


def test_force_pass_of_two_beads_is_johnsons_force():
    m = Hertz()
    R = m.radius
    box = np.full(3, 10 * R)
    d = np.array([0.6, -0.8, 0.0])
    delta = 3e-4 * R
    x = np.array([[0.4, 0.5, 0.5], [0.4, 0.5, 0.5]]) * box
    x[1] += (2 * R - delta) * d
    fp = evaluate(box, x / box, R, m.k, m.kso)
    np.testing.assert_allclose(fp.forces[1], _johnson_force(delta) * d, rtol=1e-10)
