"""PeriTriaxController: a stable FCC crystal is brought to the goal stress and converges."""

import numpy as np
import pytest
from scipy.optimize import brentq

from beadpress.engine.config import Config
from beadpress.engine.contact import Hertz
from beadpress.engine.simulate import run


def _fcc_spacing_at(sigma0, m):
    # FCC, nearest distance r: sigma = (K z / 2) F(delta) r / (3 V), V/K = r^3 / sqrt(2), z = 12
    def p(r):
        return 12 / 2 * m.force(2 * m.radius - r) * r / (3 * r**3 / np.sqrt(2)) - sigma0
    return brentq(p, 1.5 * m.radius, 2 * m.radius * (1 - 1e-12))


def test_fcc_reaches_goal_and_converges():
    cfg = Config().with_overrides(["packing.lattice='fcc'", "packing.cells=2", "packing.perturbation=1e-4"])
    res = run(cfg, write=False)
    s = res.summary
    assert s["converged"] and s["steps"] < cfg.loading.max_steps
    np.testing.assert_allclose(s["stress"], -1e6, rtol=1.1e-3)
    assert s["unbalanced"] < 1e-3
    assert s["coordination"] == pytest.approx(12.0)
    m = Hertz()
    r = _fcc_spacing_at(1e6, m)
    phi_exact = np.pi / (3 * np.sqrt(2)) * (2 * m.radius / r) ** 3
    assert s["phi"] == pytest.approx(phi_exact, rel=2e-3)
    # strains follow the lattice spacing
    np.testing.assert_allclose(s["strain"], np.log(r / (2 * m.radius)), rtol=3e-2)


def test_deviatoric_goal_and_max_steps():
    cfg = Config().with_overrides(["packing.lattice='fcc'", "packing.cells=2", "loading.dsigma=0.3",
                                   "loading.max_steps=3000"])
    res = run(cfg, write=False)
    s = res.summary
    assert not s["converged"] and s["steps"] == 3000 and "not converged" in s["status"]
    res = run(cfg.with_overrides(["loading.max_steps=2000000"]), write=False)
    s = res.summary
    assert s["converged"]
    np.testing.assert_allclose(s["stress"], [-0.7e6, -1e6, -1e6], rtol=1.1e-3)


def test_one_goal_formula_everywhere():
    """The goal stress has one owner (controller.triaxial_goal); every user gives the same numbers, bit for bit."""
    import numpy as np

    from beadpress.engine import stability, writers
    from beadpress.engine.config import Config
    from beadpress.engine.controller import triaxial_goal
    from beadpress.study.phases import goal_stress

    for sigma0, dsigma in ((1e6, 0.0), (1e6, 0.15), (3.3e5, 0.07), (1e7, -0.4)):
        cfg = Config().with_overrides([f"loading.sigma0={sigma0}", f"loading.dsigma={dsigma}"])
        want = triaxial_goal(sigma0, dsigma)
        assert want[0] == -sigma0 + dsigma * sigma0 and want[1] == want[2] == -sigma0
        for got in (cfg.loading.goal, cfg.loading.controller().goal, stability.goal_of(cfg), writers._goal(cfg),
                    goal_stress(sigma0, dsigma)):
            assert np.array_equal(np.asarray(got, dtype=float), want)
