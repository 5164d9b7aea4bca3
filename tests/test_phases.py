"""Exact reference crystals (beadpress.study.phases) against runs that do not collapse, and `beadpress phases`."""

import json
import subprocess
import sys

import numpy as np
import pytest

import beadpress
from beadpress.engine.config import Config
from beadpress.study.phases import goal_stress, reference, table


def _ideal_run(lattice, **extra):
    # the ideal SC and BCC lattices are unstable at the goal (stability certificate): "stop" keeps them there
    # (status "unstable") instead of kicking them into a collapse
    ov = [f'packing.lattice="{lattice}"', "packing.cells=2", "packing.perturbation=0.0", "engine.threads=1",
          "loading.on_unstable='stop'"]
    ov += [f"{k}={v}" for k, v in extra.items()]
    return beadpress.run(Config().with_overrides(ov), write=False).summary


@pytest.fixture(scope="module")
def ideal_runs():
    return {lat: _ideal_run(lat) for lat in ("sc", "bcc")}


@pytest.mark.parametrize("lattice", ["sc", "bcc"])
def test_exact_reference_matches_non_collapsing_run(ideal_runs, lattice):
    s = ideal_runs[lattice]
    assert s["unstable"] and s["phase"] == f"defect-free {lattice}", s["phase"]
    # 1) the exact solution at the stress the run actually reached: the same state to 1e-4
    r = reference(lattice, 1e6, goal=s["stress"])
    for got, want in [(s["energy_per_bead"], r.energy_per_bead), (s["enthalpy_per_bead"], r.enthalpy_per_bead),
                      (s["phi"], r.phi)]:
        assert got == pytest.approx(want, rel=1e-4)
    assert np.allclose(s["strain"], r.strain, rtol=1e-4, atol=0)
    # 2) E0/H0/phi0 at the goal sigma0: phi and H to 1e-4; E to the run's stress tolerance
    #    (E ~ sigma^(5/3), and the run stops within rel_stress_tol = 1e-3 of its goal)
    r0 = reference(lattice, 1e6)
    assert s["phi"] == pytest.approx(r0.phi, rel=1e-4)
    assert s["enthalpy_per_bead"] == pytest.approx(r0.enthalpy_per_bead, rel=1e-4)
    dev = max(abs(x / -1e6 - 1) for x in s["stress"])
    assert abs(s["energy_per_bead"] / r0.energy_per_bead - 1) <= 5 / 3 * dev * 1.05 + 1e-6


def test_known_values_at_1e_minus_3_young():
    sc, bcc, fcc = (reference(lat, 1e6) for lat in ("sc", "bcc", "fcc"))
    assert sc.phi == pytest.approx(0.55468, abs=2e-5) and sc.coordination == 6
    assert bcc.phi == pytest.approx(0.70806, abs=2e-5) and bcc.coordination == 8
    assert fcc.coordination == 12
    for r in (sc, bcc, fcc):
        assert np.allclose(r.stress, -1e6, rtol=1e-12)


def test_ci16_relaxed_matches_bcc_collapse():
    # BCC 2^3 with a 1e-6 R perturbation collapses to defect-free cI16; its x is the relaxed one
    s = _ideal_run("bcc", **{"packing.perturbation": 1e-6})
    assert s["phase"] == "defect-free cI16"
    r = reference("ci16", 1e6, goal=s["stress"])
    assert 0.02 < r.ci16_x < 0.05
    assert s["energy_per_bead"] == pytest.approx(r.energy_per_bead, rel=1e-4)
    assert s["phi"] == pytest.approx(r.phi, rel=1e-5)
    assert r.residual_force < 1e-7


def test_ranking_and_triaxial_goal():
    refs = table(1e6)
    order = [r.lattice for r in refs]
    assert set(order[:2]) == {"fcc", "hcp"} and order[2:] == ["ci16", "bcc", "sh", "sc"]
    assert refs[0].enthalpy_per_bead < refs[-1].enthalpy_per_bead
    # deviatoric goal: three different scale factors, stress on the goal, affine (balanced) for BCC
    r = reference("bcc", 1e6, 0.2)
    assert np.allclose(r.stress, goal_stress(1e6, 0.2), rtol=1e-9)
    # only the 8 <111> contacts carry load, all equal: sigma_xx / sigma_yy = (s_x / s_y)^2
    assert r.residual_force < 1e-9 and r.coordination == 8
    assert np.exp(r.strain[0] - r.strain[1]) == pytest.approx(np.sqrt(0.8), rel=1e-9)
    sh = reference("sh", 1e6)
    assert np.allclose(sh.stress, -1e6, rtol=1e-9)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "beadpress.cli", "phases", *args], capture_output=True, text=True,
                          timeout=120)


def test_cli_table_and_json():
    p = _cli("--sigma0", "1e6", "--lattices", "sc,bcc", "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert [x["lattice"] for x in d] == ["bcc", "sc"]
    p = _cli("--lattices", "bcc,fcc")
    assert p.returncode == 0 and "fcc" in p.stdout.splitlines()[2]


@pytest.mark.parametrize("args,word", [(["--sigma0", "-1"], "--sigma0"), (["--lattices", "diamond"], "diamond"),
                                       (["--sigma0", "abc"], "sigma0"), (["--set", "material.young=0"], "young")])
def test_cli_bad_input(args, word):
    p = _cli(*args)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) <= 2 and word in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize("lattice", ["sc", "bcc"])
def test_exact_reference_matches_a_tightly_converged_run(lattice):
    # With the stress evaluated every step (global_update = 1) YADE's controller converges far inside its
    # default tolerance (its between-update stress prediction is what stalls it ~8e-4 short of the goal),
    # so E0, H0 and phi0 can be compared with a run directly at 1e-4.
    s = _ideal_run(lattice, **{"loading.global_update": 1, "loading.rel_stress_tol": 1e-5,
                               "loading.abs_stress_tol": 10.0, "output.identify": "false"})
    assert s["unstable"] and s["stability"]["negative_modes"] > 0
    r0 = reference(lattice, 1e6)
    assert s["energy_per_bead"] == pytest.approx(r0.energy_per_bead, rel=1e-4)
    assert s["enthalpy_per_bead"] == pytest.approx(r0.enthalpy_per_bead, rel=1e-4)
    assert s["phi"] == pytest.approx(r0.phi, rel=1e-4)
