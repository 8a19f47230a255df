"""Practical designs: the shipped constraint set, gains on a bound named, and the
peak-command constraint (design/nlp_peak.py) checked against finite differences and an
independent integration of the closed loop."""
from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from beamnlp.cli import main
from beamnlp.design import nlp_peak
from beamnlp.design.problem import active_bounds, problem_from_config
from beamnlp.design.solvers import solve

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
#: a design of configs/experimental.yaml (thesis set, IPOPT): gains only, a point to test at
GAINS = {"G_sys": 1.0, "G_th": 1.15452, "G_ST1": -0.1465, "G_ST2": -0.998962, "G_ST3": -2.29838,
         "G_thdot": 6.91773, "G_ST2dot": -1.84563, "G_ST3dot": -0.0576961, "G_est_th": 6.04575,
         "G_est_ST2": 5.82404, "G_est_ST3": 3.99128}


@pytest.mark.parametrize("name,floor", [("experimental", 0.8), ("example", 3.0)])
def test_default_configs_carry_the_thesis_constraint_set(name, floor):
    p = problem_from_config(CONFIGS / f"{name}.yaml")
    t = problem_from_config(CONFIGS / "thesis" / f"{name}_sensitivity.yaml")
    assert p.estimator_window == t.estimator_window == (-55.0, -35.0)
    assert p.min_imag_lowest == t.min_imag_lowest == floor
    assert p.solver == "ipopt" and p.objective == "sensitivity"


def test_active_bounds_names_the_gain_on_its_bound():
    p = problem_from_config(CONFIGS / "experimental.yaml")
    G = p.loop.gains_vector(GAINS)
    assert active_bounds(p, G, 100.0) == []
    G[p.names.index("G_est_th")] = 99.99999            # the old default design's value
    assert active_bounds(p, G, 100.0) == ["G_est_th"]
    assert active_bounds(p, G, None) == []             # no gain bound: nothing binds
    G[p.names.index("G_th")] = -100.0
    assert active_bounds(p, G, 100.0) == ["G_th", "G_est_th"]
    q = replace(p, bounds={"G_th": (-100.0, 5.0)}, fixed={"G_sys": 1.0})
    G[p.names.index("G_th")] = 4.9999
    assert active_bounds(q, G, 100.0) == ["G_th", "G_est_th"]
    G[p.names.index("G_th")] = 4.9
    assert active_bounds(q, G, 100.0) == ["G_est_th"]
    G[p.names.index("G_est_ST2")] = 1e-3                # the estimators' floor
    assert "G_est_ST2" in active_bounds(q, G, 100.0)


def test_result_json_and_summary_name_a_binding_bound(tmp_path, capsys):
    """The old default (no window, no floor), one run from the small start: min PI drives
    G_est_th onto the bound 100 (estimator poles towards -1000); the JSON names it and the
    summary says so. (The multistart's reference chain ends off the bound on this problem.)"""
    text = (CONFIGS / "experimental.yaml").read_text()
    cfg = tmp_path / "old.yaml"
    cfg.write_text("\n".join(ln for ln in text.splitlines()
                             if not ln.strip().startswith(("estimator_window", "min_imag_lowest", "solver_options"))) + "\n")
    out = tmp_path / "r.json"
    assert main(["design", str(cfg), "--single", "--json", str(out), "--quiet"]) == 0
    d = json.loads(out.read_text())
    p = problem_from_config(cfg)
    assert p.estimator_window is None and p.min_imag_lowest is None
    on = [k for k, v in d["gains"].items() if k != "G_sys" and abs(abs(v) - 100.0) <= 1e-2]
    assert on and d["bound_active"] == on
    G = p.loop.gains_vector(d["gains"])
    assert np.max(np.linalg.eigvals(p.loop.A(G)).real) <= p.max_real + 1e-6
    assert f"on a gain bound: {', '.join(on)}" in capsys.readouterr().out


def _pc(**kw):
    pc = {"manoeuvre": "slew", "v_max": 10.0, "horizon_s": 0.4, "step_s": 0.01, "theta_deg": 45.0}
    pc.update(kw)
    return pc


@pytest.mark.parametrize("pc", [_pc(horizon_s=0.15), _pc(manoeuvre="initial", theta_deg=20.0, horizon_s=0.15),
                                {"manoeuvre": "impulse", "v_max": 1.0, "horizon_s": 0.1, "step_s": 0.01,
                                 "tip_lb_s": 0.002, "x_over_L": 1.0}])
def test_peak_rows_derivatives_against_finite_differences(pc):
    p = problem_from_config(CONFIGS / "experimental.yaml")
    lp = p.loop
    G = lp.gains_vector(GAINS)
    f = nlp_peak.response_function(lp, pc, G)
    g = ca.MX.sym("g", lp.n_gains)
    J = ca.Function("J", [g], [ca.jacobian(f(g), g)])
    rng = np.random.default_rng(0)
    lam = rng.normal(size=f.size1_out(0))
    H = ca.Function("H", [g], [ca.hessian(ca.dot(ca.DM(lam), f(g)), g)[0]])
    Ja, Ha = np.array(J(G)), np.array(H(G))
    h = 1e-4          # the squarings amplify rounding to ~1e-11: smaller steps measure noise
    Jf = np.zeros_like(Ja)
    Hf = np.zeros_like(Ha)
    for k in range(lp.n_gains):
        e = np.zeros(lp.n_gains)
        e[k] = h * max(1.0, abs(G[k]))
        Jf[:, k] = (np.array(f(G + e)) - np.array(f(G - e))).ravel() / (2 * e[k])
        Hf[:, k] = (lam @ np.array(J(G + e)) - lam @ np.array(J(G - e))) / (2 * e[k])
    assert np.max(np.abs(Ja)) > 1e-3
    assert np.max(np.abs(Ja - Jf)) < 1e-6 * np.max(np.abs(Ja))
    assert np.max(np.abs(Ha - Hf)) < 1e-5 * np.max(np.abs(Ha))


def _ivp_command(lp, G, pc, t):
    """V_a(t) by integrating z' = A z + b theta_ref with scipy's DOP853 (no expm at all)."""
    A = lp.A(G)
    z0 = np.zeros(lp.n_states)
    th = 0.0
    if pc["manoeuvre"] == "slew":
        th = math.radians(pc["theta_deg"])
    elif pc["manoeuvre"] == "initial":
        z0[0] = math.radians(pc["theta_deg"])
    b = lp.b_theta_ref(G) * th
    sol = solve_ivp(lambda _t, z: A @ z + b, (0.0, t[-1]), z0, method="DOP853", t_eval=t,
                    rtol=1e-11, atol=1e-13)
    c, d = lp.va_row(G)
    return c @ sol.y + d * lp.reference_input(G, th)


@pytest.mark.parametrize("man", ["slew", "initial"])
def test_peak_recomputed_independently(man):
    p = problem_from_config(CONFIGS / "experimental.yaml")
    lp = p.loop
    G = lp.gains_vector(GAINS)
    pc = _pc(manoeuvre=man, theta_deg=45.0 if man == "slew" else 20.0, horizon_s=1.0)
    t = nlp_peak.sample_times(pc)
    u_rows = np.array(nlp_peak.response_function(lp, pc, G)(G)).ravel()
    u_ivp = _ivp_command(lp, G, pc, t)
    t_np, u_np = nlp_peak.response(lp, G, pc)
    assert np.allclose(t_np, t)
    scale = np.max(np.abs(u_ivp))
    assert scale > 1.0
    assert np.max(np.abs(u_rows - u_ivp)) < 1e-6 * scale
    assert np.max(np.abs(u_np - u_ivp)) < 1e-6 * scale
    assert abs(nlp_peak.peak_command_v(lp, G, pc) - np.max(np.abs(u_ivp))) < 1e-6 * scale


@pytest.mark.parametrize("bad,key", [
    ("{manoeuvre: slew, v_max: 10, foo: 1}", "constraints.peak_command.foo"),
    ("{manoeuvre: twirl, v_max: 10}", "constraints.peak_command.manoeuvre"),
    ("{manoeuvre: slew}", "constraints.peak_command.v_max"),
    ("{manoeuvre: slew, v_max: 0}", "constraints.peak_command.v_max"),
    ("{manoeuvre: impulse, v_max: 1, theta_deg: 3}", "constraints.peak_command.theta_deg"),
    ("{manoeuvre: slew, v_max: 1, step_s: 0.00001, horizon_s: 60}", "constraints.peak_command.step_s"),
    ("7", "constraints.peak_command"),
])
def test_peak_command_config_errors(tmp_path, capsys, bad, key):
    text = (CONFIGS / "experimental_vmax.yaml").read_text()
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("\n".join(f"  peak_command: {bad}" if ln.strip().startswith("peak_command:") else ln
                             for ln in text.splitlines()) + "\n")
    out = tmp_path / "r.json"
    assert main(["design", str(cfg), "--json", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"'{key}'" in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("solver", ["reference", "scipy"])
def test_other_solvers_refuse_the_peak_command(solver):
    p = problem_from_config(CONFIGS / "experimental_vmax.yaml", solver)
    r = solve(p, solver)
    assert r.status == "failed" and "peak_command is not supported" in r.message


def test_peak_constrained_design_meets_the_bound_where_the_unconstrained_does_not():
    """A reduced design (short horizon, coarse steps, no window rows) from a start whose slew
    command peaks above v_max: IPOPT's answer meets |V_a| <= v_max by the independent
    integration; the same problem without the constraint ends above it."""
    p = problem_from_config(CONFIGS / "experimental_vmax.yaml")
    pc = _pc(v_max=4.0, horizon_s=0.5, step_s=0.01)
    q = replace(p, estimator_window=None, min_imag_lowest=None, peak_command=pc, start=GAINS)
    opts = {"max_iter": 80, "strategy": "exact-first", "fallback": False}     # one IPOPT run each
    r = solve(q, "ipopt", **opts)
    r0 = solve(replace(q, peak_command=None), "ipopt", **opts)
    assert r.success and r0.success
    t = nlp_peak.sample_times(pc, refine=10)
    for res, below in ((r, True), (r0, False)):
        G = q.loop.gains_vector(res.gains)
        assert np.max(np.linalg.eigvals(q.loop.A(G)).real) <= q.max_real + 1e-6
        peak = np.max(np.abs(_ivp_command(q.loop, G, pc, t)))
        assert (peak <= pc["v_max"] * (1 + 1e-3)) == below, (res.status, peak)
    assert r.extra["recheck"]["peak_command_v"] <= pc["v_max"] * (1 + 1e-6)


@pytest.mark.parametrize("objective", ["sensitivity", "gain_norm"])
def test_exact_share_hessian_against_finite_differences(objective):
    """The share rows' exact Hessian (eigenvector second derivatives) against central
    differences of their exact gradients; gain_norm leaves G_sys free, so d2A enters too."""
    from beamnlp.design import nlp
    p = replace(problem_from_config(CONFIGS / "experimental.yaml"), objective=objective)
    b = nlp._Builder(p, objective, "eig", {}, nlp.NOISE_BANDWIDTH_RAD_S, 1e-3)
    m = b.model
    G = p.loop.gains_vector(dict(GAINS, G_sys=1.3 if objective == "gain_norm" else 1.0))
    x = G[m.free]
    m.reset_tracking()
    m.eig_jac(x)
    H, Hf = m.share_hess(x), m.share_hess_fd(x)
    assert H.shape == (3, len(x), len(x)) and np.max(np.abs(H)) > 1e-2
    assert np.max(np.abs(H - Hf)) < 1e-6 * np.max(np.abs(H))


def test_pot_noise_gain_derivatives_recheck_and_config(tmp_path):
    """max_pot_noise_gain: the H2 gain from pot noise to V_a, exact gradient and Hessian (central
    differences), grows with the hub-rate gain, is rechecked, and a bad value names its key."""
    from beamnlp.design.nlp_noise import POT, noise_gain
    from beamnlp.design.problem import evaluate
    from beamnlp.errors import ConfigError
    p = problem_from_config(CONFIGS / "example.yaml")
    assert p.max_pot_noise_gain is not None
    G = p.loop.gains_vector({"G_sys": 1.3, "G_th": 64.2, "G_ST1": 15.0, "G_ST2": 5.5, "G_ST3": -16.1,
                             "G_thdot": 26.5, "G_ST2dot": -47.9, "G_ST3dot": -65.5, "G_est_th": 4.9,
                             "G_est_ST2": 4.3, "G_est_ST3": 4.7})
    v, g, H = noise_gain(p.loop, G, hessian=True, channels=POT)
    gf, Hf = np.zeros_like(g), np.zeros_like(H)
    for k in range(len(G)):
        e = np.zeros_like(G)
        e[k] = 1e-6 * max(1.0, abs(G[k]))
        gf[k] = (noise_gain(p.loop, G + e, channels=POT) - noise_gain(p.loop, G - e, channels=POT)) / (2 * e[k])
        Hf[:, k] = (noise_gain(p.loop, G + e, gradient=True, channels=POT)[1]
                    - noise_gain(p.loop, G - e, gradient=True, channels=POT)[1]) / (2 * e[k])
    assert np.max(np.abs(g - gf)) <= 1e-6 * np.max(np.abs(g))
    assert np.max(np.abs(H - Hf)) <= 1e-4 * np.max(np.abs(H))
    k = p.names.index("G_thdot")
    assert g[k] > 0                                   # more rate gain, more pot noise on V_a
    # the recheck reports it and fails a design above the budget
    G2 = G.copy()
    G2[k] *= 4.0
    d = evaluate(p, G2)
    assert d.details["pot_noise_gain"][0] == pytest.approx(noise_gain(p.loop, G2, channels=POT))
    assert d.details["pot_noise_gain"][0] > p.max_pot_noise_gain and "max_pot_noise_gain" in d.details["violated"]
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant: example\ncontroller: {structure: full}\nconstraints: {max_real: -2.5, max_pot_noise_gain: -1}\n")
    with pytest.raises(ConfigError, match="max_pot_noise_gain"):
        problem_from_config(bad)


def test_kkt_certificate_counts_the_active_peak_command_samples():
    """A design whose peak command binds is a KKT point only with the peak rows: the independent
    test (kkt.kkt_check) includes the active samples, so IPOPT's certified answer stays
    ``optimal``; without them the same point fails the test. The bound is a fraction of the
    thesis design's peak; which fraction gives a certified answer with the peak binding depends
    on IPOPT's path (rounding moves it: 0.8 before the compiled kernels, 0.79 since), so the
    test takes the first fraction, in a fixed order, that does."""
    from beamnlp.config import Ctx
    from beamnlp.design.kkt import kkt_check
    from beamnlp.design.multistart import reference_chain, solve_from
    from beamnlp.design.nlp_peak import parse_peak_command, peak_command_v
    base = problem_from_config(CONFIGS / "thesis" / "experimental_sensitivity.yaml")
    ref = solve_from(base, base.start_vector(), "reference")
    pc0 = parse_peak_command({"manoeuvre": "slew", "v_max": 1e6, "horizon_s": 0.3, "step_s": 0.01}, Ctx("t"))
    pk = peak_command_v(base.loop, base.loop.gains_vector(ref.gains), pc0)
    for frac in (0.8, 0.79, 0.9, 0.7, 0.85):
        p = replace(base, peak_command={**pc0, "v_max": frac * pk})
        r = reference_chain(p, p.start_vector(), "ipopt", {"max_iter": 200})
        G = p.loop.gains_vector(r.gains) if r.success else None
        if r.status == "optimal" and peak_command_v(p.loop, G, p.peak_command) == \
                pytest.approx(p.peak_command["v_max"], rel=1e-4):
            break
    else:
        pytest.fail("no fraction of the list gave a certified design with the peak command binding")
    with_rows = kkt_check(p, G, 100.0)
    without = kkt_check(replace(p, peak_command=None), G, 100.0)
    assert with_rows.n_active > without.n_active
    assert with_rows.residual < without.residual
    assert with_rows.certified                 # IPOPT's test and the independent one agree


def test_example_default_design_is_held_by_the_pot_noise_budget_not_a_gain_bound(tmp_path, capsys):
    """configs/example.yaml: min PI used to put G_thdot on the solver's bound 100; with the
    pot-noise budget the design is off every gain bound, the budget binds, and the summary says
    so (the reference chain alone: ``--starts 0``)."""
    from beamnlp.design.nlp_noise import POT, noise_gain
    out = tmp_path / "ex.json"
    rc = main(["design", str(CONFIGS / "example.yaml"), "--starts", "0", "--workers", "1", "--json", str(out)])
    d = json.loads(out.read_text())
    assert rc == 0 and d["status"] in ("optimal", "feasible")
    p = problem_from_config(CONFIGS / "example.yaml")
    G = p.loop.gains_vector(d["gains"])
    assert d["bound_active"] == [] and np.max(np.abs(G)) < 99.0
    pot = noise_gain(p.loop, G, channels=POT)                 # recomputed here
    assert pot == pytest.approx(p.max_pot_noise_gain, rel=1e-4)
    assert np.max(np.linalg.eigvals(p.loop.A(G)).real) <= p.max_real + 1e-6
    assert "pot-noise gain: " in capsys.readouterr().out
