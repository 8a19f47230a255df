"""The robust design's report: renders a ``RobustResult`` (``beamnlp.studies.robust``).

``write(result, out)`` writes report.md, design.json, results.json and the figures; every
number in the prose is read from the result (the rig's effects, the criteria, the seeds).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..jsonio import write_json
from ..loop.closedloop import ClosedLoop
from ..plant.model import preset
from ..studies.robust import (HF_SPLIT_HZ, LAST_WINDOW_S, MANOEUVRES, VARIANTS, Candidate, DURATION_S,
                              RobustResult, passes, round3)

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




def _plot_runs(runs, path, title, va_peak: float = 10.0):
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
        row[2].axhline(va_peak, color="k", lw=0.5, ls="--")
        row[2].axhline(-va_peak, color="k", lw=0.5, ls="--")
        row[2].set_ylim(-15, 15)
        ok = passes(m)
        row[0].set_title(" ".join(f"{k}{_mark(v)}" for k, v in ok.items()), fontsize=7, loc="left")
        for a in row:
            a.grid(alpha=0.3)
    axes[0, 0].set_title("θ (deg)\n" + axes[0, 0].get_title(loc="left"), fontsize=8, loc="left")
    axes[0, 1].set_title("ST1, noise-free (V)", fontsize=8)
    axes[0, 2].set_title(f"V_a command (V), ±{va_peak:g} V dashed", fontsize=8)
    for a in axes[-1]:
        a.set_xlabel("t (s)")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot_eigs(c: Candidate, path, max_real: float):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    for label, kw in VARIANTS:
        loop = ClosedLoop(preset("experimental", **kw), c.structure)
        ev = np.linalg.eigvals(loop.A(c.vector(loop, True)))
        ax.plot(ev.real, ev.imag, "o", mfc="none", ms=5, label=label)
    ax.axvline(max_real, color="r", lw=0.8, ls="--", label=f"max_real = {max_real:g}")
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



def _rig_words(R: RobustResult) -> dict:
    """The rig's effects and the criteria as the prose names them (read from the result)."""
    e, c = R.effects, R.criteria
    return {"friction": f"{e['coulomb_friction']['torque_lb_in']:g} lb in",
            "sat": f"±{e['actuator_saturation']['volts']:g} V",
            "noise": (f"{e['sensor_noise']['volts_rms']:g} V rms + {e['sensor_noise']['hum_60hz_volts']:g} V of "
                      "60 Hz hum"),
            "modes": f"{e['unmodelled_modes']['count']}-mode",
            "noise_rms": f"{e['sensor_noise']['volts_rms']:g} V",
            "final": f"{c['final_error_deg']:g}°", "cycle": f"{c['limit_cycle_deg']:g}°",
            "settle": f"{c['settle_s']:g} s", "hf": f"{c['va_hf_rms']:g} V", "peak": f"{c['va_peak']:g} V",
            "split": f"{HF_SPLIT_HZ:g} Hz", "last": f"{LAST_WINDOW_S:g} s", "dur": f"{DURATION_S:g} s",
            "max_real": f"{R.max_real:g}".replace("-", "−")}


def _seed_caveat(R: RobustResult) -> str:
    """What the many-seed statistics add to the worst-of-the-table summary (empty when every
    criterion held on every seed)."""
    if not R.seed_statistics:
        return ""
    short = [(man, st, k, n) for man, st in R.seed_statistics.items() for k, n in st.short()]
    n = {st.seeds for st in R.seed_statistics.values()}
    if not short:
        return (f" Over {'/'.join(str(x) for x in sorted(n))} independent noise seeds every criterion holds on "
                "every seed (table below).")
    miss = "; ".join(f"{man} {k} on {cnt} of {st.seeds}" for man, st, k, cnt in short)
    return (f" Over more noise realisations (seeds 1..{max(n)}, table below) not every criterion holds on "
            f"every seed: {miss}.")


def _multistart_words(res) -> str:
    """How the robust design's multistart went, from its record."""
    ms = (res.extra or {}).get("multistart")
    if not ms:
        return "one start"
    sp = ms["spread"]
    kkt = (res.extra or {}).get("kkt") or {}
    cert = (f"; the independent KKT test (noise-gain rows included) gives residual {kkt['residual']:.2g}"
            if kkt.get("residual") is not None else "")
    return (f"{ms['n_starts']} starts, {sp['successes']} successful, {ms['optimal']} certified optimal, PI "
            f"{_fmt(sp['pi_min'], 4)} ... {_fmt(sp['pi_max'], 4)}{cert}")


def _summary(R: RobustResult) -> list:
    r0, res, w_ = R.robust_candidate, R.design, _rig_words(R)
    if r0 is None:
        return ["The robust design did not solve; see design.json.", ""]
    w = {m: v.worst_over_seeds for m, v in r0.runs.items()}
    ok_all = r0.meets_every_criterion
    L = [f"The multi-model NLP design ({res.status}, PI {res.pi:.4g} on the nominal plant, position-loop "
         f"stiffness {r0.stiffness_lb_in_per_rad:.3g} lb in/rad) {'meets' if ok_all else 'does not meet'} "
         f"every criterion (docs/robust.md) in the nonlinear simulation on the exact {w_['modes']} plant with Coulomb "
         f"friction and stiction ({w_['friction']}), {w_['sat']} saturation, strain noise {w_['noise']} "
         f"and gains rounded to three significant digits, worst case over noise seeds "
         f"{list(R.seeds)}: 45° slew final error {w['slew45']['final_error_deg']:.3g}°, θ varies "
         f"{w['slew45']['limit_cycle_deg']:.3g}° over the last {w_['last']}, θ settles in "
         f"{w['slew45']['settle_theta_s']:.3g} s "
         f"and ST1 in {w['slew45']['settle_st1_s']:.3g} s, V_a above {w_['split']} {w['slew45']['va_hf_rms_v']:.3g} V rms, "
         f"peak |V_a| {w['slew45']['va_peak_v']:.3g} V; 20° initial displacement final error "
         f"{w['init20']['final_error_deg']:.3g}°, settling {w['init20']['settle_theta_s']:.3g} s / "
         f"{w['init20']['settle_st1_s']:.3g} s, V_a above {w_['split']} {w['init20']['va_hf_rms_v']:.3g} V rms."
         + _seed_caveat(R)
         + f" Its eigenvalues are left of {w_['max_real']} on every plant variant it was designed for "
         f"({'yes' if r0.eig_ok_all_variants else 'NO'}, recomputed from the gains with numpy)."]
    return L + [""]


def _others_and_criteria(R: RobustResult) -> list:
    w = _rig_words(R)
    first = 1 if R.robust_candidate is not None else 0
    fails = [f"**{e.label}** fails {', '.join(e.failed()) if e.failed() else 'nothing'}" for e in R.candidates[first:]]
    return ["The other designs on the same rig (thesis-style ones, the robust gains without the shaper, "
            "and integral action instead of a stiff loop): " + "; ".join(fails) + ".", "",
            f"Criteria (docs/robust.md): final |θ − target| ≤ {w['final']}; no limit cycle (θ range over the last "
            f"{w['last']} of {w['dur']} < {w['cycle']}); θ within max(2 % of the manoeuvre, 0.5°) of the target "
            f"and the root strain ST1 of the simulated beam (noise-free gauge, low-passed at {w['split']} by a "
            f"zero-phase 4th-order Butterworth: the jitter above {w['split']} that the strain noise drives through "
            f"the loop is what the V_a criterion judges) within 2 % of its peak after {w['settle']}; RMS of V_a "
            f"above {w['split']} < {w['hf']}; |V_a| ≤ {w['peak']} (the amplifier input). Metrics are the worst "
            "over the noise seeds. The unfiltered "
            "ST1 settling time is also given ('raw'): on the small 20° manoeuvre 2 % of the peak is about the "
            "noise-driven jitter of the beam itself.", ""]


def _law(R: RobustResult) -> list:
    L = ["## The robust law and its gains", "", "```",
         "V_a    = G_sys (r(t) - G_th Thm - G_ST1 x_1 - G_ST2 x_2 - G_ST3 x_3 - G_thdot w_th)",
         "x_c'   = G_lp_c (ST_c - x_c)                 c = 1, 2, 3   (x_c(0) = ST_c(0))",
         f"w_th'  = G_est_th (Thm' - g2 w_th),  g2 = {R.robust.structure.g2 if R.robust else 10.0:g}   (w_th(0) = 0)",
         "r(t)   = G_th G_pot theta_f(t),  theta_f = w^3/(s+w)^3 theta_ref started at theta(0)",
         "         theta_f(t) = theta_ref + (theta(0) - theta_ref) e^{-wt} (1 + wt + (wt)^2/2)",
         "```", ""]
    r0 = R.robust_candidate
    if r0 is not None:
        L += ["| gain | value | rounded (3 digits) |", "|---|---|---|"]
        for k, v in r0.candidate.gains.items():
            L.append(f"| {k} | {v:.6g} | {round3(v):.3g} |")
        L.append(f"| shaper ω (rad/s) | {R.robust.shaper} | |")
        eq = R.robust.sim_gains(False)
        L += ["", "The same law in the thesis's form (each low-pass is a position gain plus a rate estimator "
              "with g0 = G_lp/g2 and G_cdot = −G_c/g0; exact, see `thesis_law_equivalent`): "
              + ", ".join(f"{k} = {v:.4g}" for k, v in eq.items()) + "."]
    return L + [""]


def _verification(R: RobustResult) -> list:
    L = ["## Verification table (worst over noise seeds)", "",
         "| design | manoeuvre | final err (°) | θ range last 2 s (°) | settle θ (s) | settle ST1 (s) | "
         "ST1 raw (s) | peak torque (lb in) | peak \\|V_a\\| (V) | V_a > 20 Hz rms (V) | criteria |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in R.candidates:
        for man, v in e.runs.items():
            w = v.worst_over_seeds
            crit = " ".join(f"{k}{_mark(x)}" for k, x in v.passes.items())
            if w.get("diverged"):
                L.append(f"| {e.label} | {man} | diverged | | | | | | | | {crit} |")
                continue
            L.append(f"| {e.label} | {man} | {_fmt(w['final_error_deg'])} | {_fmt(w['limit_cycle_deg'])} | "
                     f"{_fmt(w['settle_theta_s'])} | {_fmt(w['settle_st1_s'])} | {_fmt(w['settle_st1_raw_s'])} | "
                     f"{_fmt(w['peak_torque_lb_in'])} | "
                     f"{_fmt(w['va_peak_v'])} | {_fmt(w['va_hf_rms_v'])} | {crit} |")
    L.append("")
    if R.seed_statistics:
        L += ["", "How often each criterion holds for the robust design over independent noise realisations "
              "(seeds 1..N of the strain noise and hum phase):", "",
              "| manoeuvre | seeds | final | limit cycle | settle | noise | amplifier | all |",
              "|---|---|---|---|---|---|---|---|"]
        for man, st in R.seed_statistics.items():
            c = st.counts
            L.append(f"| {man} | {st.seeds} | {c['final']} | {c['limit_cycle']} | {c['settle']} | "
                     f"{c['noise']} | {c['amplifier']} | {st.all} |")
    L += ["", "![45 deg slew](response_slew45.png)", "", "![20 deg initial displacement](response_init20.png)", ""]
    return L


def _eigen_section(R: RobustResult) -> list:
    L = ["## Eigenvalue constraints on every plant variant (recomputed from the gains)", "",
         "| design | stiffness (lb in/rad) | " + " | ".join(v[0] for v in VARIANTS) + " |",
         "|---|---|" + "---|" * len(VARIANTS)]
    for e in R.candidates:
        cells = [f"{r['max_real']:.3g} {_mark(r['meets'])}" for r in e.eigen_check]
        L.append(f"| {e.label} | {e.stiffness_lb_in_per_rad:.3g} | " + " | ".join(cells) + " |")
    L += ["", f"Each cell: max Re λ (1/s) with the exact gains, ✓ when ≤ {_rig_words(R)['max_real']}. Noise H2 "
          "gain (V rms per V/√Hz, strain noise to V_a) per variant is in results.json."]
    if R.robust_candidate is not None:
        L += ["", "![eigenvalues](eigenvalues_robust.png)"]
    if R.hub_variants:
        L += ["", "### The robust design in the nonlinear simulator with the hub damping varied", "",
              "| hub damping (lb in s) | manoeuvre | final err (°) | θ range last 2 s (°) | settle θ / ST1 (s) | V_a > 20 Hz (V) | criteria |",
              "|---|---|---|---|---|---|---|"]
        for v in R.hub_variants:
            m = v.metrics
            crit = " ".join(f"{k}{_mark(x)}" for k, x in v.passes.items())
            if m.get("diverged"):
                L.append(f"| {v.hub_damping} | {v.manoeuvre} | diverged | | | | {crit} |")
            else:
                L.append(f"| {v.hub_damping} | {v.manoeuvre} | {m['final_error_deg']:.3g} | {m['limit_cycle_deg']:.3g} | "
                         f"{m['settle_theta_s']:.3g} / {m['settle_st1_s']:.3g} | {m['va_hf_rms_v']:.3g} | {crit} |")
    return L


def _frontier_section(R: RobustResult) -> list:
    if not R.frontier:
        return []
    L = ["", "## The frontier: what each constraint costs", "",
         "Each row re-solves the robust problem with one bound moved (the others as configured) and "
         "simulates the 45° slew on the rig. `None` = the constraint removed. A row at the configured "
         "value is the robust design itself (not solved again). The other rows start from the robust "
         "design's gains (continuation; for a bound tighter than configured that is the only start, with "
         "the iteration cap named in 'from'); a removed constraint also from the problem's own starts (the "
         "configured start and its random starts); a row whose looser neighbour did better is solved "
         "again from that answer. The best start wins ('from'; 'starts': how many were solved). "
         "`not_converged`: no start reached a point meeting every constraint (no infeasibility is "
         "claimed).", "",
         "| constraint | value | status | PI | stiffness (lb in/rad) | noise gain | slew final err (°) | "
         "V_a > 20 Hz (V) | from | starts |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for r in R.frontier:
        s = r.slew or {}
        L.append(f"| {r.vary} | {_fmt(r.value)} | {r.status} | {_fmt(r.pi, 4)} | {_fmt(r.stiffness)} | "
                 f"{_fmt(r.noise_gain)} | {_fmt(s.get('final_error_deg'))} | {_fmt(s.get('va_hf_rms_v'))} | "
                 f"{r.started_from} | {r.starts} |")
    return L


def _notes(R: RobustResult) -> list:
    w = _rig_words(R)
    return ["", "## Notes", "",
            "- Thesis-style designs run with a step reference, as the thesis ran them; the row "
            "'robust gains, step reference' shows what the shaper buys: with the stiff loop a 45° step "
            f"asks for far more than {w['sat']}.",
            "- 'integral action, no stiffness bound' (configs/robust_integral.yaml) is the other road to a "
            "small final error: the integrator winds up while the hub is stuck, breaks it free, and the hub "
            "sticks again on the other side: a friction limit cycle (hunting), which the stiff loop avoids. "
            "Its config starts it where an earlier 5-start search went (see the config).",
            "- Every design here is what `beamnlp design <config>` gives (the project's default multistart, "
            "docs/nlp.md); 'min gain norm (full)' is configs/experimental.yaml with `objective: gain_norm`.",
            "- The shaper sits outside the loop and changes no closed-loop eigenvalue; its triple pole "
            f"at −ω is left of {w['max_real']}.",
            "- ST1 settling uses the noise-free strain of the simulated beam (the measured one carries the "
            f"{w['noise_rms']} noise and the hum for ever).", ""]


def report(R: RobustResult) -> str:
    """report.md's text."""
    L = ["# The robust design: deadband- and noise-robust at once", "",
         f"Generated by `beamnlp robust --out results/robust` from `{R.config}` "
         f"in {R.wall_s:.0f} s (design {R.design_wall_s:.1f} s). The design is the multistart of "
         f"`beamnlp design {R.config} --json results/robust/design.json` (the same starts, the same gain set): "
         + _multistart_words(R.design) + ".", "",
         "## Summary", ""]
    L += _summary(R) + _others_and_criteria(R) + _law(R) + _verification(R) + _eigen_section(R)
    L += _frontier_section(R) + _notes(R)
    return "\n".join(L) + "\n"


def figures(R: RobustResult, out: Path) -> list:
    w = _rig_words(R)
    files = []
    for man, _, _ in MANOEUVRES:
        runs = [(e.label, *e.traces[man]) for e in R.candidates if e.traces[man][0] is not None]
        f = out / f"response_{man}.png"
        _plot_runs(runs, f, f"{man}: exact {w['modes']} plant, friction+stiction {w['friction']}, {w['sat']}, "
                   "strain noise, 3-digit gains", R.criteria["va_peak"])
        files.append(f)
    if R.robust_candidate is not None:
        _plot_eigs(R.robust, out / "eigenvalues_robust.png", R.max_real)
        files.append(out / "eigenvalues_robust.png")
    return files


def write(R: RobustResult, out: Path) -> list:
    """design.json, results.json, report.md and the figures into ``out``; the files written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "design.json", R.design.to_json())
    files = figures(R, out)
    write_json(out / "results.json", R.to_json())
    (out / "report.md").write_text(report(R))
    return [out / "design.json"] + files + [out / "results.json", out / "report.md"]
