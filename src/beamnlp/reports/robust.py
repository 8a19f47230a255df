"""The design the thesis could not reach (issue 8): deadband- and noise-robust at once.

The robust law (configs/robust.yaml; README "The robust law"):

    V_a = G_sys (r(t) - G_th Thm - sum_c G_c x_c - G_thdot w_th)
    x_c' = G_lp_c (m_c - x_c)            c = ST1, ST2, ST3  (first-order low-pass per gauge)
    w_th' = G_est_th (Thm' - g2 w_th)      (the thesis's rate estimator, on the pot only)
    r(t) = G_th G_pot theta_f(t),  theta_f = omega^3/(s + omega)^3 theta_ref, from theta(0)

No strain-rate estimator (the thesis's noise instability), strain fed back only through
low-passes (a strictly proper noise path to V_a), a stiff position loop (the deadband
f / stiffness <= 0.5 deg) and a reference shaper so that the stiff loop does not saturate the
amplifier on large manoeuvres. The gains come from one multi-model NLP (IPOPT): every
eigenvalue of every plant variant left of -2.5, stiffness bound, noise H2 bound, then the
minimum PI on the nominal plant.

Verification runs the nonlinear simulator on the exact 6-mode plant with Coulomb friction
and stiction, saturation, strain noise with 60 Hz hum and gains rounded to three significant
digits, and the same for the thesis-style designs, so that the trade-off is visible.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.signal import butter, sosfiltfilt

from ..design.nlp_noise import noise_gain
from ..design.problem import DesignProblem, problem_from_config
from ..design.solvers import solve
from ..experiment import Experiment
from ..jsonio import write_json
from ..loop.closedloop import ClosedLoop, Structure, thesis_law_equivalent
from ..plant.model import preset
from .thesis import THESIS
from ..sim import simulate_experiment
from ..sim.config import round_sig

#: the rig as issue 8 specifies it (SPEC.md section 5 vocabulary)
RIG_EFFECTS = {"coulomb_friction": {"torque_lb_in": 0.28125},
               "actuator_saturation": {"volts": 10.0},
               "sensor_noise": {"volts_rms": 0.02, "hum_60hz_volts": 0.03},
               "unmodelled_modes": {"count": 6}}
MANOEUVRES = (("slew45", 0.0, 45.0), ("init20", 20.0, 0.0))
DURATION_S = 8.0
SAMPLE_S = 0.001
#: the acceptance criteria of issue 8
CRIT = {"final_error_deg": 0.5, "limit_cycle_deg": 0.2, "settle_s": 5.0, "va_hf_rms": 0.05,
        "va_peak": 10.0}
#: plant variants the design must be stable on: (label, preset kwargs)
VARIANTS = (("thesis integrals, hub 0.72", {}),
            ("exact 6 modes, hub 0.72", {"integrals": "exact", "count": 6}),
            ("thesis integrals, hub 0.36", {"hub_damping": 0.36}),
            ("thesis integrals, hub 1.44", {"hub_damping": 1.44}),
            ("exact 6 modes, hub 0.36", {"integrals": "exact", "count": 6, "hub_damping": 0.36}),
            ("exact 6 modes, hub 1.44", {"integrals": "exact", "count": 6, "hub_damping": 1.44}))


def round3(x: float) -> float:
    """Three significant digits, as the analog computer's pots were set."""
    return round_sig(x, 3)


@dataclass
class Candidate:
    """One controller to verify: its law, gains (named) and optional reference shaper."""

    label: str
    structure: Structure
    gains: dict
    shaper: float | None = None
    source: str = ""
    design: dict = field(default_factory=dict)

    def vector(self, loop: ClosedLoop, rounded: bool) -> np.ndarray:
        G = loop.gains_vector(self.gains)
        return np.array([round3(v) for v in G]) if rounded else G

    def sim_gains(self, rounded: bool = True) -> dict:
        """Gains of the thesis's law that implement this controller exactly (for the simulator)."""
        loop = ClosedLoop(preset("experimental"), self.structure)
        G = self.vector(loop, rounded)
        eq = thesis_law_equivalent(self.structure, G)
        if eq is None:
            raise ValueError(f"{self.label}: no thesis-law equivalent for the simulator")
        return {k: float(v) for k, v in eq[1].items()}


def _hf_rms(x: np.ndarray, dt: float, f0: float = 20.0) -> float:
    """RMS of the part of x above f0 Hz (FFT brick-wall high-pass over the whole record)."""
    F = np.fft.rfft(x - np.mean(x))
    f = np.fft.rfftfreq(len(x), dt)
    F[f < f0] = 0.0
    return float(np.sqrt(np.mean(np.fft.irfft(F, len(x)) ** 2)))


def _settle(t, y, target, band):
    """Last time |y - target| > band (0 if never outside)."""
    out = np.flatnonzero(np.abs(y - target) > band)
    if len(out) == 0:
        return 0.0
    if out[-1] == len(t) - 1:
        return float("inf")
    return float(t[out[-1] + 1])


def simulate_candidate(c: Candidate, init_deg: float, ref_deg: float, *, effects=None, seed=1,
                       duration=DURATION_S, plant_kwargs=None):
    """One nonlinear run of a candidate (gains rounded); returns (SimResult, metrics)."""
    t = np.arange(0.0, duration + 1e-9, SAMPLE_S)
    plant = preset("experimental", **(plant_kwargs or {}))
    e = Experiment(name=c.label, plant=plant, plant_spec="experimental", gains=c.sim_gains(True),
                   g2=c.structure.g2, t=t, channels={}, initial={"theta_deg": init_deg},
                   reference_deg=ref_deg, reference_shaper=c.shaper)
    res = simulate_experiment(e, RIG_EFFECTS if effects is None else effects, seed=seed)
    th = np.degrees(res.theta)
    if not np.all(np.isfinite(th)):
        return res, {"diverged": True}
    amp = abs(ref_deg - init_deg)
    n = res.plant.n
    st1_raw = res.states[:, :n] @ res.plant.T[1]      # root strain of the beam, noise-free gauge (V)
    # the noise-driven jitter above 20 Hz is the noise criterion's business (the same 20 Hz
    # split the V_a criterion uses); settling is judged on the vibration below it
    st1 = sosfiltfilt(butter(4, 20.0, fs=1.0 / SAMPLE_S, output="sos"), st1_raw)
    pk = float(np.max(np.abs(st1))) or 1.0
    va = res.channels["Va"]
    last = th[t >= duration - 2.0]
    m = {"diverged": False,
         "final_error_deg": float(abs(th[-1] - ref_deg)),
         "limit_cycle_deg": float(np.ptp(last)),
         "settle_theta_s": _settle(t, th, ref_deg, max(0.02 * amp, 0.5)),
         "settle_st1_s": _settle(t, st1, 0.0, 0.02 * pk),
         "settle_st1_raw_s": _settle(t, st1_raw, 0.0, 0.02 * float(np.max(np.abs(st1_raw)))),
         "peak_torque_lb_in": res.peak_torque,
         "rms_torque_lb_in": res.rms_torque,
         "va_peak_v": float(np.max(np.abs(va))),
         "va_hf_rms_v": _hf_rms(va, SAMPLE_S),
         "stuck_s": float(res.info.get("stuck_time_s", 0.0))}
    return res, m


def passes(m: dict) -> dict:
    """Which acceptance criteria a run meets."""
    if m.get("diverged"):
        return {k: False for k in ("final", "limit_cycle", "settle", "noise", "amplifier")}
    return {"final": m["final_error_deg"] <= CRIT["final_error_deg"],
            "limit_cycle": m["limit_cycle_deg"] < CRIT["limit_cycle_deg"],
            "settle": m["settle_theta_s"] <= CRIT["settle_s"] and m["settle_st1_s"] <= CRIT["settle_s"],
            "noise": m["va_hf_rms_v"] < CRIT["va_hf_rms"],
            "amplifier": m["va_peak_v"] <= CRIT["va_peak"]}


def eigen_check(c: Candidate, max_real: float = -2.5) -> list:
    """Max Re lambda of the candidate (exact and rounded gains) on every plant variant."""
    rows = []
    for label, kw in VARIANTS:
        loop = ClosedLoop(preset("experimental", **kw), c.structure)
        mr = [float(np.max(np.linalg.eigvals(loop.A(c.vector(loop, r))).real)) for r in (False, True)]
        nz = noise_gain(loop, c.vector(loop, False))
        rows.append({"plant": label, "max_real": mr[0], "max_real_rounded": mr[1],
                     "meets": mr[0] <= max_real + 1e-6, "noise_gain": float(nz)})
    return rows


def _candidate_from_result(label, problem: DesignProblem, res, source) -> Candidate:
    return Candidate(label=label, structure=problem.loop.structure, gains=dict(res.gains),
                     shaper=(problem.prefilter or {}).get("omega_rad_s"), source=source,
                     design=res.to_json())


def _design_task(problem):
    """One IPOPT design of the study (top level: a pool or Dask can run it); (result, wall s)."""
    t0 = time.perf_counter()
    res = solve(problem, "ipopt")
    return res, time.perf_counter() - t0


def _thesis_style_problems(configs: Path) -> list:
    out = []
    for label, cfg, objective in (("min gain norm (full)", "experimental.yaml", "gain_norm"),
                                  ("min sensitivity (full)", "experimental.yaml", None),
                                  ("min PI (partial)", "partial_min_pi.yaml", None),
                                  ("max stiffness (partial)", "partial_max_stiffness.yaml", None)):
        pr = problem_from_config(configs / cfg)
        if objective:
            pr = replace(pr, objective=objective)
        out.append((label, pr, f"configs/{cfg}"))
    return out


def _solve_designs(problems, workers, scheduler) -> list:
    """IPOPT on every problem as one batch, (result, wall s) in order."""
    from ..executor import TaskError, run_batch

    out = run_batch(_design_task, [p for _, p in problems], workers=workers, scheduler=scheduler,
                    desc="robust designs", keys=[label for label, _ in problems])
    from ..errors import InputError

    for r in out:                 # every design of the study is needed: a failed task stops it here
        if isinstance(r, TaskError):
            if isinstance(r.exception, InputError):
                raise r.exception
            raise RuntimeError(f"robust study: design {r}")
    return out


def _thesis_style_from(solved, log) -> list:
    out = []
    for (label, pr, cfg), (res, wall) in solved:
        log(f"   {label}: {res.status}, PI {res.pi:.4g}, stiffness "
            f"{pr.loop.position_stiffness(pr.loop.gains_vector(res.gains)):.3g} lb in/rad, {wall:.1f} s")
        if res.success:
            out.append(_candidate_from_result(label, pr, res, cfg))
    t81 = dict(THESIS["table_8_1"])
    out.append(Candidate("thesis Table 8.1 'robust' (full)", Structure.named("full"), t81,
                         source="seed Table 8.1"))
    return out


def thesis_style_candidates(configs: Path, log, workers=None, scheduler=None) -> list:
    """The project's min-gain-norm, min-sensitivity (full) and partial designs, and Table 8.1."""
    probs = _thesis_style_problems(configs)
    solved = _solve_designs([(label, pr) for label, pr, _ in probs], workers, scheduler)
    return _thesis_style_from(list(zip(probs, solved)), log)


# ---------------------------------------------------------------------------- the study
def _fmt(v, nd=3):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float) and not np.isfinite(v):
        return "never"
    return f"{v:.{nd}g}" if isinstance(v, float) else str(v)


def _mark(ok: bool) -> str:
    return "✓" if ok else "✗"


def _frontier_task(task) -> dict:
    """One frontier point: re-solve with one bound moved, simulate the 45 deg slew (top level)."""
    problem, key, v = task
    pr = replace(problem, **{key: v})
    t0 = time.perf_counter()
    res = solve(pr, "ipopt")
    G = pr.loop.gains_vector(res.gains) if res.success else None
    row = {"vary": key, "value": v, "status": res.status, "pi": res.pi,
           "stiffness": pr.loop.position_stiffness(G) if G is not None else None,
           "noise_gain": max(noise_gain(lp, G) for lp in pr.loops) if G is not None else None,
           "wall_s": time.perf_counter() - t0}
    if res.success:
        c = _candidate_from_result(f"{key}={v}", pr, res, "frontier")
        _, m = simulate_candidate(c, 0.0, 45.0)
        row.update({"final_error_deg": m.get("final_error_deg"), "va_hf_rms_v": m.get("va_hf_rms_v"),
                    "settle_theta_s": m.get("settle_theta_s")})
    return row


def frontier(problem: DesignProblem, log, stiffness=(None, 16.0, 32.2, 40.0, 60.0),
             noise=(None, 60.0, 40.0, 30.0), workers=None, scheduler=None) -> list:
    """What each constraint costs: re-solve with one bound moved, the rest as configured (one batch)."""
    from ..executor import TaskError, run_batch

    tasks = [(problem, key, v) for key, values in (("min_stiffness", stiffness), ("max_noise_gain", noise))
             for v in values]
    rows = run_batch(_frontier_task, tasks, workers=workers, scheduler=scheduler, desc="robust frontier",
                     keys=[f"{k} = {v}" for _, k, v in tasks])
    for i, ((_, key, v), row) in enumerate(zip(tasks, rows)):
        if isinstance(row, TaskError):
            rows[i] = row = {"vary": key, "value": v, "status": "failed", "pi": float("nan"),
                             "stiffness": None, "noise_gain": None, "wall_s": 0.0, "error": row.error}
        log(f"   frontier {key} = {v}: {row['status']}, PI {row['pi']:.4g}")
    return rows


def _plot_runs(runs, path, title):
    """Small multiples: one row per design (θ, noise-free ST1, V_a), limits clipped to the useful range."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(runs), 3, figsize=(13, 1.9 * len(runs) + 0.8), sharex=True, squeeze=False)
    for row, (label, res, m) in zip(axes, runs):
        t = res.t
        th = np.degrees(res.theta)
        st1 = res.states[:, :res.plant.n] @ res.plant.T[1]
        row[0].plot(t, th, color="C0")
        row[0].set_ylim(-5, 70)
        row[0].set_ylabel(label, fontsize=7)
        row[1].plot(t, st1, color="C1", lw=0.8)
        row[1].set_ylim(-3, 3)
        row[2].plot(t, res.channels["Va"], color="C2", lw=0.4)
        row[2].axhline(10, color="k", lw=0.5, ls="--")
        row[2].axhline(-10, color="k", lw=0.5, ls="--")
        row[2].set_ylim(-15, 15)
        ok = passes(m)
        row[0].set_title(" ".join(f"{k}{_mark(v)}" for k, v in ok.items()), fontsize=7, loc="left")
        for a in row:
            a.grid(alpha=0.3)
    axes[0, 0].set_title("θ (deg)\n" + axes[0, 0].get_title(loc="left"), fontsize=8, loc="left")
    axes[0, 1].set_title("ST1, noise-free (V)", fontsize=8)
    axes[0, 2].set_title("V_a command (V), ±10 V dashed", fontsize=8)
    for a in axes[-1]:
        a.set_xlabel("t (s)")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot_eigs(c: Candidate, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    for label, kw in VARIANTS:
        loop = ClosedLoop(preset("experimental", **kw), c.structure)
        ev = np.linalg.eigvals(loop.A(c.vector(loop, True)))
        ax.plot(ev.real, ev.imag, "o", mfc="none", ms=5, label=label)
    ax.axvline(-2.5, color="r", lw=0.8, ls="--", label="max_real = -2.5")
    ax.set_xscale("symlog", linthresh=10)
    ax.set_xlim(right=0.5)
    ax.set_xlabel("Re λ (1/s)")
    ax.set_ylabel("Im λ (rad/s)")
    ax.set_title(f"closed-loop eigenvalues of '{c.label}' (rounded gains) on every plant variant")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _sim_task(task):
    """One nonlinear run of the verification batch (top level: a pool or Dask can run it).

    Returns (SimResult or None, metrics); the SimResult only when ``keep`` (it is plotted)."""
    c, init, ref, seed, effects, keep = task
    r, m = simulate_candidate(c, init, ref, effects=effects, seed=seed)
    return (r if keep else None), m


def _run_sims(tasks, workers, scheduler, log) -> list:
    from ..executor import TaskError, run_batch

    keys = [f"{c.label} {init:g}->{ref:g} deg, seed {s}" + (f", hub {e['hub_damping']['c_lb_in_s']}" if e else "")
            for c, init, ref, s, e, _ in tasks]
    out = run_batch(_sim_task, tasks, workers=workers, scheduler=scheduler, desc="robust verification",
                    keys=keys)
    for i, r in enumerate(out):
        if isinstance(r, TaskError):     # reported by the executor; here a failed run fails every criterion
            log(f"   run failed: {r}")
            out[i] = (None, {"diverged": True, "error": r.error})
    return out


def run_study(out: Path, config: Path, configs_dir: Path, *, quick: bool = False,
              seeds=(1, 2, 3), log=None, workers=None, scheduler=None) -> int:
    """Design, verify and compare; writes report.md, design.json, results.json and figures."""
    log = log or (lambda s: print(s, file=sys.stderr))
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    problem = problem_from_config(config)
    log(f"robust design: {config} ({len(problem.loops)} plants)")
    # the robust design, the thesis-style designs and the integral-action one are independent:
    # one batch of IPOPT solves (beamnlp.executor)
    styles = _thesis_style_problems(configs_dir)
    alt = configs_dir / "robust_integral.yaml"
    pr_i = problem_from_config(alt) if alt.is_file() and not quick else None
    jobs = [("robust design", problem)] + [(label, pr) for label, pr, _ in styles]
    if pr_i is not None:
        jobs.append(("integral action", pr_i))
    solved = _solve_designs(jobs, workers, scheduler)
    res, design_s = solved[0]
    write_json(out / "design.json", res.to_json())
    log(f"   {res.status}: PI {res.pi:.4g}, max Re {res.max_real:.4g}, {design_s:.1f} s")
    if not res.success:
        log("   the robust design failed; see design.json")
    robust = _candidate_from_result("robust (this design)", problem, res, str(config))
    cands = [robust] if res.success else []
    log("thesis-style designs:")
    cands += _thesis_style_from(list(zip(styles, solved[1:1 + len(styles)])), log)
    noshaper = replace(robust, label="robust gains, step reference (no shaper)", shaper=None)
    if res.success:
        cands.append(noshaper)
    if pr_i is not None:
        # the other road to a small final error: integral action instead of a stiff loop
        res_i, wall_i = solved[-1]
        log(f"   integral action instead of stiffness: {res_i.status}, PI {res_i.pi:.4g}, {wall_i:.1f} s")
        if res_i.success:
            cands.append(_candidate_from_result("integral action, no stiffness bound", pr_i, res_i,
                                                str(alt)))

    results = {"config": str(config), "design": res.to_json(), "design_wall_s": design_s,
               "criteria": CRIT, "effects": RIG_EFFECTS, "seeds": list(seeds), "candidates": []}
    # every nonlinear run below is one task of one batch (beamnlp.executor): (candidate,
    # manoeuvre, noise seed, hub damping); the noise seed is part of the task, so where and in
    # which order the runs happen changes nothing; identical runs are done once
    nseed = 5 if quick else 20
    hubs = (0.36, 0.72, 1.44)
    tasks, index = [], {}

    def task(ci, man, s, hub=None):
        k = (ci, man, s, hub)
        if k not in index:
            index[k] = len(tasks)
            _, init, ref = next(m for m in MANOEUVRES if m[0] == man)
            eff = None
            if hub is not None:
                eff = dict(RIG_EFFECTS)
                eff["hub_damping"] = {"c_lb_in_s": hub}
            tasks.append((cands[ci], init, ref, s, eff, hub is None and s == seeds[0]))
        return index[k]

    for ci in range(len(cands)):
        for man, _, _ in MANOEUVRES:
            for s in seeds:
                task(ci, man, s)
    if res.success:                       # cands[0] is the robust design
        for man, _, _ in MANOEUVRES:
            for s in range(1, nseed + 1):
                task(0, man, s)
        for hub in hubs:
            for man, _, _ in MANOEUVRES:
                task(0, man, 1, hub)
    runs = _run_sims(tasks, workers, scheduler, log)

    table = []
    runs_by_man = {m[0]: [] for m in MANOEUVRES}
    for ci, c in enumerate(cands):
        entry = {"label": c.label, "source": c.source, "gains": c.gains, "shaper_omega_rad_s": c.shaper,
                 "law": {"position": list(c.structure.position), "rate": list(c.structure.rate),
                         "lowpass": list(c.structure.lowpass)},
                 "eigen_check": eigen_check(c), "runs": {}}
        loop0 = ClosedLoop(preset("experimental"), c.structure)
        entry["stiffness_lb_in_per_rad"] = loop0.position_stiffness(c.vector(loop0, False))
        for man, init, ref in MANOEUVRES:
            per_seed = []
            for s in seeds:
                r, m = runs[index[(ci, man, s, None)]]
                per_seed.append(m)
                if s == seeds[0]:
                    runs_by_man[man].append((c.label, r, m))
            ok = [passes(m) for m in per_seed]
            allok = {k: all(o[k] for o in ok) for k in ok[0]}
            num = [k for k in per_seed[0] if k not in ("diverged", "error")]
            worst = {"diverged": any(m.get("diverged") for m in per_seed)}
            if not worst["diverged"]:
                worst.update({k: max(m[k] for m in per_seed) for k in num})
            entry["runs"][man] = {"worst_over_seeds": worst, "per_seed": per_seed, "passes": allok}
        entry["eig_ok_all_variants"] = all(r["meets"] for r in entry["eigen_check"])
        entry["eig_ok_required"] = all(r["meets"] for r in entry["eigen_check"][:4])
        results["candidates"].append(entry)
        table.append(entry)
        log(f"   verified {c.label}")

    # how often the criteria hold over many noise realisations (the table above is worst-of-3)
    seed_stats = {}
    if res.success:
        for man, init, ref in MANOEUVRES:
            oks = [passes(runs[index[(0, man, s, None)]][1]) for s in range(1, nseed + 1)]
            seed_stats[man] = {"seeds": nseed, **{k: sum(o[k] for o in oks) for k in oks[0]},
                               "all": sum(all(o.values()) for o in oks)}
        results["robust_seed_statistics"] = seed_stats
        log(f"   noise-seed statistics: {seed_stats}")

    # stability of the robust design in the nonlinear simulator on the hub-damping variants
    variant_runs = []
    if res.success:
        for hub in hubs:
            for man, init, ref in MANOEUVRES:
                m = runs[index[(0, man, 1, hub)]][1]
                variant_runs.append({"hub_damping": hub, "manoeuvre": man, **m, "passes": passes(m)})
        results["robust_hub_variants_sim"] = variant_runs

    fr = []
    if res.success and not quick:
        log("frontier:")
        fr = frontier(problem, log, workers=workers, scheduler=scheduler)
    results["frontier"] = fr

    for man, init, ref in MANOEUVRES:
        _plot_runs([x for x in runs_by_man[man] if x[1] is not None], out / f"response_{man}.png",
                   f"{man}: exact 6-mode plant, friction+stiction 0.28125 lb in, ±10 V, strain noise, 3-digit gains")
    if res.success:
        _plot_eigs(robust, out / "eigenvalues_robust.png")
    results["wall_s"] = time.perf_counter() - t_start
    write_json(out / "results.json", results)
    (out / "report.md").write_text(_report(results, table, variant_runs, fr, res, robust, config, seed_stats))
    log(f"robust study done in {results['wall_s']:.0f} s -> {out}")
    return 0 if (res.success and table and all(
        all(table[0]["runs"][m]["passes"].values()) for m in table[0]["runs"]) and table[0]["eig_ok_all_variants"]) else 1


def _report(results, table, variant_runs, fr, res, robust, config, seed_stats=None) -> str:
    L = ["# The robust design: deadband- and noise-robust at once", ""]
    L.append(f"Generated by `beamnlp robust --out results/robust` from `{config}` "
             f"in {results['wall_s']:.0f} s (design {results['design_wall_s']:.1f} s). "
             f"`beamnlp design {config} --json results/robust/design.json` produces the same gain set.")
    L.append("")
    r0 = table[0] if table and table[0]["label"].startswith("robust (") else None
    L.append("## Summary")
    L.append("")
    if r0 is not None:
        ok_all = all(all(r0["runs"][m]["passes"].values()) for m in r0["runs"])
        w = {m: r0["runs"][m]["worst_over_seeds"] for m in r0["runs"]}
        L.append(
            f"The multi-model NLP design ({res.status}, PI {res.pi:.4g} on the nominal plant, position-loop "
            f"stiffness {r0['stiffness_lb_in_per_rad']:.3g} lb in/rad) {'meets' if ok_all else 'does not meet'} "
            f"every criterion of issue 8 in the nonlinear simulation on the exact 6-mode plant with Coulomb "
            f"friction and stiction (0.28125 lb in), ±10 V saturation, strain noise 0.02 V rms + 0.03 V of "
            f"60 Hz hum and gains rounded to three significant digits, worst case over noise seeds "
            f"{results['seeds']}: 45° slew final error {w['slew45']['final_error_deg']:.3g}°, θ varies "
            f"{w['slew45']['limit_cycle_deg']:.3g}° over the last 2 s, θ settles in {w['slew45']['settle_theta_s']:.3g} s "
            f"and ST1 in {w['slew45']['settle_st1_s']:.3g} s, V_a above 20 Hz {w['slew45']['va_hf_rms_v']:.3g} V rms, "
            f"peak |V_a| {w['slew45']['va_peak_v']:.3g} V; 20° initial displacement final error "
            f"{w['init20']['final_error_deg']:.3g}°, settling {w['init20']['settle_theta_s']:.3g} s / "
            f"{w['init20']['settle_st1_s']:.3g} s, V_a above 20 Hz {w['init20']['va_hf_rms_v']:.3g} V rms. "
            f"Its eigenvalues are left of −2.5 on every plant variant it was designed for "
            f"({'yes' if r0['eig_ok_all_variants'] else 'NO'}, recomputed from the gains with numpy).")
    else:
        L.append("The robust design did not solve; see design.json.")
    L.append("")
    fails = []
    for e in table[1:]:
        bad = sorted({k for m in e["runs"] for k, v in e["runs"][m]["passes"].items() if not v})
        fails.append(f"**{e['label']}** fails {', '.join(bad) if bad else 'nothing'}")
    L.append("The other designs on the same rig (thesis-style ones, the robust gains without the shaper, "
             "and integral action instead of a stiff loop): " + "; ".join(fails) + ".")
    L.append("")
    L.append("Criteria (issue 8): final |θ − target| ≤ 0.5°; no limit cycle (θ range over the last 2 s "
             "of 8 s < 0.2°); θ within max(2 % of the manoeuvre, 0.5°) of the target and the root strain "
             "ST1 of the simulated beam (noise-free gauge, low-passed at 20 Hz by a zero-phase 4th-order "
             "Butterworth: the jitter above 20 Hz that the strain noise drives through the loop is what the "
             "V_a criterion judges) within 2 % of its peak after 5 s; RMS of V_a above 20 Hz < 0.05 V; "
             "|V_a| ≤ 10 V (the amplifier input). Metrics are the worst over the noise seeds. The unfiltered "
             "ST1 settling time is also given ('raw'): on the small 20° manoeuvre 2 % of the peak is about the "
             "noise-driven jitter of the beam itself.")
    L.append("")
    L.append("## The robust law and its gains")
    L.append("")
    L.append("```")
    L.append("V_a    = G_sys (r(t) - G_th Thm - G_ST1 x_1 - G_ST2 x_2 - G_ST3 x_3 - G_thdot w_th)")
    L.append("x_c'   = G_lp_c (ST_c - x_c)                 c = 1, 2, 3   (x_c(0) = ST_c(0))")
    L.append("w_th'  = G_est_th (Thm' - g2 w_th),  g2 = 10   (w_th(0) = 0)")
    L.append("r(t)   = G_th G_pot theta_f(t),  theta_f = w^3/(s+w)^3 theta_ref started at theta(0)")
    L.append("         theta_f(t) = theta_ref + (theta(0) - theta_ref) e^{-wt} (1 + wt + (wt)^2/2)")
    L.append("```")
    L.append("")
    if r0 is not None:
        L.append("| gain | value | rounded (3 digits) |")
        L.append("|---|---|---|")
        for k, v in r0["gains"].items():
            L.append(f"| {k} | {v:.6g} | {round3(v):.3g} |")
        L.append(f"| shaper ω (rad/s) | {robust.shaper} | |")
        eq = robust.sim_gains(False)
        L.append("")
        L.append("The same law in the thesis's form (each low-pass is a position gain plus a rate estimator "
                 "with g0 = G_lp/g2 and G_cdot = −G_c/g0; exact, see `thesis_law_equivalent`): "
                 + ", ".join(f"{k} = {v:.4g}" for k, v in eq.items()) + ".")
    L.append("")
    L.append("## Verification table (worst over noise seeds)")
    L.append("")
    hdr = ("| design | manoeuvre | final err (°) | θ range last 2 s (°) | settle θ (s) | settle ST1 (s) | "
           "ST1 raw (s) | peak torque (lb in) | peak \\|V_a\\| (V) | V_a > 20 Hz rms (V) | criteria |")
    L += [hdr, "|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in table:
        for man in e["runs"]:
            w = e["runs"][man]["worst_over_seeds"]
            p = e["runs"][man]["passes"]
            crit = " ".join(f"{k}{_mark(v)}" for k, v in p.items())
            if w.get("diverged"):
                L.append(f"| {e['label']} | {man} | diverged | | | | | | | | {crit} |")
                continue
            L.append(f"| {e['label']} | {man} | {_fmt(w['final_error_deg'])} | {_fmt(w['limit_cycle_deg'])} | "
                     f"{_fmt(w['settle_theta_s'])} | {_fmt(w['settle_st1_s'])} | {_fmt(w['settle_st1_raw_s'])} | "
                     f"{_fmt(w['peak_torque_lb_in'])} | "
                     f"{_fmt(w['va_peak_v'])} | {_fmt(w['va_hf_rms_v'])} | {crit} |")
    L.append("")
    if seed_stats:
        L.append("")
        L.append("How often each criterion holds for the robust design over independent noise realisations "
                 "(seeds 1..N of the strain noise and hum phase):")
        L.append("")
        L.append("| manoeuvre | seeds | final | limit cycle | settle | noise | amplifier | all |")
        L.append("|---|---|---|---|---|---|---|---|")
        for man, st in seed_stats.items():
            L.append(f"| {man} | {st['seeds']} | {st['final']} | {st['limit_cycle']} | {st['settle']} | "
                     f"{st['noise']} | {st['amplifier']} | {st['all']} |")
    L.append("")
    L.append("![45 deg slew](response_slew45.png)")
    L.append("")
    L.append("![20 deg initial displacement](response_init20.png)")
    L.append("")
    L.append("## Eigenvalue constraints on every plant variant (recomputed from the gains)")
    L.append("")
    L.append("| design | stiffness (lb in/rad) | " + " | ".join(v[0] for v in VARIANTS) + " |")
    L.append("|---|---|" + "---|" * len(VARIANTS))
    for e in table:
        cells = [f"{r['max_real']:.3g} {_mark(r['meets'])}" for r in e["eigen_check"]]
        L.append(f"| {e['label']} | {e['stiffness_lb_in_per_rad']:.3g} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("Each cell: max Re λ (1/s) with the exact gains, ✓ when ≤ −2.5. Noise H2 gain (V rms per V/√Hz, "
             "strain noise to V_a) per variant is in results.json.")
    if r0 is not None:
        L.append("")
        L.append("![eigenvalues](eigenvalues_robust.png)")
    if variant_runs:
        L.append("")
        L.append("### The robust design in the nonlinear simulator with the hub damping varied")
        L.append("")
        L.append("| hub damping (lb in s) | manoeuvre | final err (°) | θ range last 2 s (°) | settle θ / ST1 (s) | V_a > 20 Hz (V) | criteria |")
        L.append("|---|---|---|---|---|---|---|")
        for v in variant_runs:
            crit = " ".join(f"{k}{_mark(x)}" for k, x in v["passes"].items())
            if v.get("diverged"):
                L.append(f"| {v['hub_damping']} | {v['manoeuvre']} | diverged | | | | {crit} |")
            else:
                L.append(f"| {v['hub_damping']} | {v['manoeuvre']} | {v['final_error_deg']:.3g} | {v['limit_cycle_deg']:.3g} | "
                         f"{v['settle_theta_s']:.3g} / {v['settle_st1_s']:.3g} | {v['va_hf_rms_v']:.3g} | {crit} |")
    if fr:
        L.append("")
        L.append("## The frontier: what each constraint costs")
        L.append("")
        L.append("Each row re-solves the robust problem with one bound moved (the others as configured) and "
                 "simulates the 45° slew on the rig. `None` = the constraint removed.")
        L.append("")
        L.append("| constraint | value | status | PI | stiffness (lb in/rad) | noise gain | slew final err (°) | V_a > 20 Hz (V) |")
        L.append("|---|---|---|---|---|---|---|---|")
        for r in fr:
            L.append(f"| {r['vary']} | {_fmt(r['value'])} | {r['status']} | {_fmt(r['pi'], 4)} | {_fmt(r['stiffness'])} | "
                     f"{_fmt(r['noise_gain'])} | {_fmt(r.get('final_error_deg'))} | {_fmt(r.get('va_hf_rms_v'))} |")
    L.append("")
    L.append("## Notes")
    L.append("")
    L.append("- Thesis-style designs run with a step reference, as the thesis ran them; the row "
             "'robust gains, step reference' shows what the shaper buys: with the stiff loop a 45° step "
             "asks for far more than ±10 V.")
    L.append("- 'integral action, no stiffness bound' (configs/robust_integral.yaml) is the other road to a "
             "small final error: the integrator winds up while the hub is stuck, breaks it free, and the hub "
             "sticks again on the other side: a friction limit cycle (hunting), which the stiff loop avoids.")
    L.append("- The shaper sits outside the loop and changes no closed-loop eigenvalue; its triple pole "
             "at −ω is left of −2.5.")
    L.append("- ST1 settling uses the noise-free strain of the simulated beam (the measured one carries the "
             "0.02 V noise and the hum for ever).")
    L.append("")
    return "\n".join(L) + "\n"
