"""The diagnosis report: DIR/report.md, DIR/diagnosis.json and figures in DIR/figures/.

Figures (matplotlib, Agg): measured vs nominal vs corrected traces per experiment; residual
energy spectra (nominal and corrected) with the nominal model's mode bands shaded; the
channel / band / window shares of the nominal residual. Nothing is written outside DIR
(and the ``--json`` path), and the writer refuses to overwrite an input file.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..jsonio import write_json
from ..diagnosis import metrics
from ..diagnosis.residuals import spectrum


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def check_outputs(paths, inputs):
    """InputError if any output path is one of the input files (never overwrite inputs)."""
    ins = {Path(p).resolve() for p in inputs}
    for p in paths:
        if Path(p).resolve() in ins:
            raise InputError("refusing to overwrite an input file", file=str(p))


def input_files(exps) -> list:
    """The YAML and CSV files of the experiments."""
    out = []
    for e in exps:
        if e.source is None:
            continue
        out.append(Path(e.source))
        import yaml

        try:
            d = yaml.safe_load(Path(e.source).read_text()) or {}
        except (OSError, UnicodeDecodeError, yaml.YAMLError):  # the loader validated it; a guard list only
            continue
        if isinstance(d, dict) and "data" in d:
            out.append(Path(e.source).parent / str(d["data"]))
    return out


def _traces(d, i, path):
    plt = _plt()
    e = d.exps[i]
    nom, cor = d.nominal.sims[i], d.verdict_model.sims[i]
    chans = e.outputs
    fig, axes = plt.subplots(len(chans), 1, figsize=(8, 1.9 * len(chans) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    for ax, c in zip(axes, chans):
        ax.plot(e.t, e.channels[c], color="k", lw=1.0, label="measured")
        ax.plot(e.t, nom[c], color="tab:blue", lw=0.9, ls="--", label="nominal model")
        if cor is not None and d.verdict_model is not d.nominal:
            ax.plot(e.t, cor[c], color="tab:red", lw=0.9, ls=":", label="corrected model")
        ax.set_ylabel(f"{c} (V)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{e.name} ({d.roles[i]}): measured vs nominal vs corrected")
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _spectra(d, i, path):
    plt = _plt()
    e = d.exps[i]
    a = d.analyses[i]
    chans = e.outputs
    fig, axes = plt.subplots(len(chans), 1, figsize=(8, 1.9 * len(chans) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    colors = ["#f2f2f2", "#dde8f5"]
    for ax, c in zip(axes, chans):
        den = metrics.channel_energy(e, c)
        for k, (key, lab, lo, hi) in enumerate(a["bands"]):
            ax.axvspan(max(lo, 1e-3), hi, color=colors[k % 2], zorder=0)
        for sims, lab, col in ((d.nominal.sims[i], "nominal", "tab:blue"),
                               (d.verdict_model.sims[i], "corrected", "tab:red")):
            if sims is None or (lab == "corrected" and d.verdict_model is d.nominal):
                continue
            r = np.where(e.channel_mask(c), e.channels[c] - sims[c], 0.0)
            f, en = spectrum(e.t, r, window=True)
            ax.loglog(f[1:], np.maximum(en[1:] / den, 1e-16), color=col, lw=0.7, label=f"residual, {lab}")
        for fm in a["modes_hz"]:
            ax.axvline(fm, color="tab:green", lw=0.6, ls="--")
        t = np.asarray(e.t)
        dt = float(np.median(np.diff(t)))
        ax.set_xlim(1.0 / (t[-1] - t[0]), 0.5 / dt)
        ax.set_ylabel(f"{c}\nenergy / signal")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{e.name}: residual energy spectra (bands shaded, nominal modes dashed)")
    axes[-1].set_xlabel("f (Hz)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _shares(where, path):
    plt = _plt()
    bd = where["breakdown"]
    fig, axes = plt.subplots(1, 3, figsize=(10, 3))
    for ax, key in zip(axes, ("channel", "band", "window")):
        items = list(bd[key].items())
        ax.bar([k for k, _ in items], [100 * v for _, v in items], color="tab:gray")
        ax.set_title(f"residual share by {key} (%)")
        ax.tick_params(axis="x", rotation=45, labelsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fmt(v, n=4):
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.{n}g}" if np.isfinite(v) else "diverged"
    return str(v)


def _params(p):
    if not isinstance(p, dict):
        return str(p)
    parts = []
    for k, v in p.items():
        parts.append(f"{k}: {_params(v)}" if isinstance(v, dict) else f"{k}={_fmt(v)}")
    return ", ".join(parts)


def _file_stem(name: str) -> str:
    """An experiment's ``name`` as part of a file name: letters, digits, ``_ . -`` kept, the rest
    (``/``, spaces, ...) as ``_``, and no ``..`` (a name is free text; a '/' in it made the figure
    path a missing folder and failed the run after the whole diagnosis)."""
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", str(name))[:80].replace("..", "__")
    return stem or "experiment"


def _figures(d, res, out: Path) -> list:
    """The traces and residual spectra of every experiment and the shares; their file stems."""
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    check_outputs(list(figs.glob("*")), input_files(d.exps))
    names = []
    for i, e in enumerate(d.exps):
        stem = f"{i:02d}_{_file_stem(e.name)}"
        _traces(d, i, figs / f"traces_{stem}.png")
        _spectra(d, i, figs / f"spectra_{stem}.png")
        names.append(stem)
    _shares(res["where"], figs / "shares.png")
    return names


def _verdict_section(res) -> list:
    g = res["gap"]
    L = ["# Sim-to-real gap diagnosis", ""]
    verdict = ", ".join(res["verdict"]) or "none (verdict: [])"
    L.append(f"**Verdict: {verdict}.** {res['reason']}. The gap (mean NRMSE over the recorded "
             f"channels) on the fit set goes {_fmt(g['fit_before'])} → {_fmt(g['fit_after'])}"
             + (f", on the held-out set {_fmt(g['holdout_before'])} → {_fmt(g['holdout_after'])}"
                if g["holdout_before"] is not None else " (no held-out experiments)")
             + f". The nominal residual is largest in channel {res['where']['channel']}, band "
             f"{res['where']['band']}, window {res['where']['window']}. "
             f"{res['simulations']} simulations.")
    if res["verdict_parameters"]:
        L += ["", "Fitted parameters (± Gauss-Newton standard error, AR(1)-corrected):", ""]
        for eff, p in res["verdict_parameters"].items():
            for k, v in p.items():
                se = res["uncertainty"].get(f"{eff}.{k}")
                L.append(f"- {eff}.{k} = {_fmt(v)}" + (f" ± {_fmt(se, 2)}" if se is not None else ""))
    return L


def _experiments_section(res) -> list:
    L = ["", "## Experiments", "",
         "| experiment | role | channel | fit % before | fit % after | recording noise (mV rms) |",
         "|---|---|---|---|---|---|"]
    for x in res["experiments"]:
        for c in x["fit_percent_before"]:
            L.append(f"| {x['name']} | {x['role']} | {c} | {x['fit_percent_before'][c]:.2f} | "
                     f"{x['fit_percent_after'][c]:.2f} | {1e3 * x['recording_noise_volts_rms']:.2f} |")
    L += ["", "## Where the gap lies (nominal model, fit experiments)", "",
          "Shares of the normalised residual energy (NRMSE²) by channel, frequency band "
          "(bands from the nominal closed-loop modes) and time window (before/after the nominal "
          "response settles).", "", "![shares](figures/shares.png)", ""]
    bd = res["where"]["breakdown"]
    for key in ("channel", "band", "window"):
        L.append(f"- by {key}: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in bd[key].items()))
    return L


def _residual_tests_section(d) -> list:
    L = ["", "Residual tests, nominal model → corrected model: whiteness by Ljung-Box over 50 lags "
         "at 5 % (share of ACF lags outside ±1.96/√N), cross-correlation with Va against the "
         "family-wise bound over ±50 lags.", "",
         "| experiment | channel | white? | ACF lags outside | Va-correlated? | max abs CCF |",
         "|---|---|---|---|---|---|"]
    after = d.residual_tests(d.verdict_model)
    for i, a in enumerate(d.analyses):
        for c, info in a["channels"].items():
            w, xc = info["whiteness"], info.get("input_xcorr", {})
            w2, xc2 = after[i][c]
            yn = lambda b: "yes" if b else "no"  # noqa: E731
            L.append(f"| {a['name']} | {c} | {yn(w['white'])} → {yn(w2['white'])} | "
                     f"{100 * w['fraction_outside']:.0f} % → {100 * w2['fraction_outside']:.0f} % | "
                     f"{yn(xc.get('correlated'))} → {yn(xc2.get('correlated'))} | "
                     f"{_fmt(xc.get('max_abs'), 3)} → {_fmt(xc2.get('max_abs'), 3)} |")
    return L


def _candidates_section(res, names) -> list:
    g = res["gap"]
    L = ["", "## Candidate effects", "",
         "Each candidate fitted on the fit experiments; gaps are the gap of docs/formats.md §4 (mean NRMSE) and "
         "the excess gap (recording-noise energy removed).", "",
         "| rank | effect | parameters | fit gap | held-out gap | fit excess | held-out excess | sims |",
         "|---|---|---|---|---|---|---|---|"]
    for k, r in enumerate(res["ranking"] + res["pairs"], 1):
        L.append(f"| {k} | {r['effect']} | {_params(r['parameters'])} | {_fmt(r['fit_gap_after'])} | "
                 f"{_fmt(r['holdout_gap_after'])} | {_fmt(r['fit_excess_gap_after'])} | "
                 f"{_fmt(r['holdout_excess_gap_after'])} | {r['simulations']} |")
    c = res["criterion"]
    L += ["", f"Nominal excess gap: fit {_fmt(g['fit_excess_before'])}, held-out "
          f"{_fmt(g['holdout_excess_before'])}. Criterion: nothing is named below an excess gap of "
          f"{c['min_gap']}; an effect must remove {100 * c['min_reduction']:.0f} % of the fit excess "
          f"and {100 * c['min_holdout_reduction']:.0f} % of the held-out excess; a pair must remove "
          f"{100 * c['pair_reduction']:.0f} % of what the best single effect leaves.", "",
          "## Traces and residual spectra", ""]
    for stem in names:
        L += [f"![traces](figures/traces_{stem}.png)", "", f"![spectra](figures/spectra_{stem}.png)", ""]
    return L


def write_report(d, out_dir, json_path=None) -> dict:
    """Write the report of a finished ``Diagnosis`` ``d``; returns the JSON dict."""
    out = Path(out_dir)
    res = d.result()
    files = [out / "report.md", out / "diagnosis.json"] + ([Path(json_path)] if json_path else [])
    check_outputs(files, input_files(d.exps))
    names = _figures(d, res, out)
    L = (_verdict_section(res) + _experiments_section(res) + _residual_tests_section(d)
         + _candidates_section(res, names))
    (out / "report.md").write_text("\n".join(L) + "\n")
    write_json(out / "diagnosis.json", res)
    if json_path:
        write_json(json_path, res)
    return res
