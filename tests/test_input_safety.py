"""The issue-17 cases, one regression test per cause (docs/input_safety.md lists them).

Every case runs ``beamnlp`` in-process through ``safety_harness.run_cli``, which checks the
contract for all of them: exit 0/1/2, no traceback, inputs byte-identical, nothing written on
exit 2, no staging folder left. Each case also names the exit code and words of the message.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from safety_harness import ROOT, SHARED, run_cli

EXP_DIR = SHARED / "examples" / "nominal"
SLEW = ROOT / "configs" / "sim" / "slew45.yaml"
DESIGN = ROOT / "configs" / "experimental.yaml"


def _w(p: Path, text, mode="w"):
    p.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


def _short_sim(d: Path, extra: str = "") -> Path:
    """slew45 shortened to 0.2 s (cheap)."""
    text = SLEW.read_text().replace("duration_s: 10.0", "duration_s: 0.2") + extra
    return _w(d / "sim.yaml", text)


def _tiny_exp(d: Path, rows: int = 60, extra: str = "", csv_text: str | None = None) -> Path:
    y = (EXP_DIR / "p45.yaml").read_text() + extra
    lines = (EXP_DIR / "p45.csv").read_text().splitlines()[:rows + 1]
    _w(d / "p45.csv", csv_text if csv_text is not None else "\n".join(lines) + "\n")
    return _w(d / "p45.yaml", y)


def _design(d: Path, text: str) -> Path:
    return _w(d / "cfg.yaml", text)


# ---------------------------------------------------------------- the cases, by cause
# each builder gets the folder and returns (argv, expected exit code, words in stderr)
def c_latin1_config(d):
    f = _w(d / "cfg.yaml", "# r\xe9glage\nplant: experimental\n".encode("latin-1"))
    return ["model", f], 2, ["UTF-8", "cfg.yaml"]


def c_latin1_csv_header(d):
    csv = "t,Va,Thm\xb5\n0,0,0\n0.01,0,0\n".encode("latin-1")
    f = _tiny_exp(d)
    _w(d / "p45.csv", csv)
    return ["simulate", f, "--out", d / "out", "--no-figures"], 2, ["UTF-8", "p45.csv"]


def c_unreadable_config(d, monkeypatch=None):
    f = _w(d / "cfg.yaml", "plant: experimental\n")
    if os.geteuid() == 0:        # root reads anything: make the read itself fail
        real = Path.read_bytes

        def deny(self):
            if self.name == "cfg.yaml":
                raise PermissionError(13, "Permission denied", str(self))
            return real(self)
        monkeypatch.setattr(Path, "read_bytes", deny)
    else:
        f.chmod(0)
    return ["model", f], 2, ["not readable"]


def c_config_is_folder(d):
    (d / "cfg.yaml").mkdir()
    return ["model", d / "cfg.yaml"], 2, ["folder"]


def c_deep_nesting(d):
    f = _w(d / "cfg.yaml", "plant: " + "[" * 20000 + "]" * 20000 + "\n")
    return ["model", f], 2, ["nested deeper"]


def c_plant_names_itself(d):
    f = _w(d / "p.yaml", "plant: p.yaml\n")
    return ["model", f], 2, ["cycle"]


def c_plants_name_each_other(d):
    _w(d / "b.yaml", "plant: a.yaml\n")
    f = _w(d / "a.yaml", "plant: b.yaml\n")
    return ["model", f], 2, ["cycle"]


def c_out_is_a_file(d):
    _w(d / "taken", "x")
    return ["simulate", _short_sim(d), "--out", d / "taken", "--no-figures"], 2, ["is a file"]


def c_out_under_a_file(d):
    _w(d / "taken", "x")
    return ["simulate", _short_sim(d), "--out", d / "taken" / "sub", "--no-figures"], 2, ["which is a file"]


def c_out_empty(d):
    return ["simulate", _short_sim(d), "--out", "", "--no-figures"], 2, ["--out", "must not be empty"]


def c_out_on_proc(d):
    # /proc passes the permission check for root, and the staging folder then failed with a
    # message naming the staging folder (".x.partial-..."), not --out
    if not Path("/proc/self").exists():
        pytest.skip("no /proc")
    return ["simulate", _short_sim(d), "--out", "/proc/beamnlp_out", "--no-figures"], 2, \
        ["--out", "/proc/beamnlp_out'"]


def c_json_is_a_folder(d):
    (d / "j").mkdir()
    return ["model", _design(d, "plant: experimental\n"), "--json", d / "j"], 2, ["is a folder"]


def c_json_dev_full(d):
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    return ["model", _design(d, "plant: experimental\n"), "--json", "/dev/full"], 2, ["not a regular file"]


def c_rootlocus_bad_extension(d):
    return ["model", _design(d, "plant: experimental\n"), "--rootlocus", d / "x.xyz"], 2, ["unsupported file type"]


def c_experiment_with_slash(d):
    return ["simulate", _short_sim(d), "--out", d / "out", "--experiment", "a/b"], 2, ["plain name"]


def c_experiment_dotdot(d):
    return ["simulate", _short_sim(d), "--out", d / "out", "--experiment", "../x"], 2, ["plain name"]


def c_diagnose_bad_out_before_work(d, monkeypatch=None):
    import beamnlp.diagnosis.core as core
    monkeypatch.setattr(core, "diagnose", lambda *a, **k: pytest.fail("diagnose ran before the output check"))
    _w(d / "taken", "x")
    return ["diagnose", _tiny_exp(d), "--out", d / "taken" / "r", "--quiet"], 2, ["which is a file"]


def c_compare_bad_json_before_work(d, monkeypatch=None):
    import beamnlp.studies.compare as cmp
    monkeypatch.setattr(cmp, "run", lambda *a, **k: pytest.fail("compare ran before the output check"))
    (d / "j").mkdir()
    return ["compare", _design(d, DESIGN.read_text()), "--out", d / "out", "--json", d / "j", "--quick"], 2, ["is a folder"]


def c_max_iter_not_a_number(d):
    f = _design(d, "plant: experimental\nsolver_options: {max_iter: abc}\n")
    return ["design", f, "--quiet"], 2, ["solver_options.max_iter"]


def c_400_digit_max_real(d):
    f = _design(d, "plant: experimental\nconstraints: {max_real: -" + "9" * 400 + "}\n")
    return ["design", f, "--quiet"], 2, ["constraints.max_real", "400 digits"]


def c_400_digit_gain(d):
    f = _short_sim(d).read_text().replace("G_th: 0.6180812043546424", "G_th: " + "7" * 400)
    f = _w(d / "sim.yaml", f)
    return ["simulate", f, "--out", d / "out"], 2, ["controller.gains.G_th", "400 digits"]


def c_control_rate_1e9(d):
    return ["simulate", _short_sim(d, "control_rate_hz: 1e9\n"), "--out", d / "out"], 2, ["control_rate_hz"]


def c_delay_tiny(d):
    # the internal step is refined to divide the delay: 1e-12 s would be 2e11 grid points
    # (a 1.46 TiB MemoryError before the memory estimate counted the delay)
    f = _short_sim(d, "effects: {time_delay: {seconds: 1e-12}}\n")
    return ["simulate", f, "--out", d / "out"], 2, ["effects.time_delay.seconds", "GiB"]


def c_csv_last_t_1e9(d):
    lines = (EXP_DIR / "p45.csv").read_text().splitlines()[:40]
    lines.append("1e9," + ",".join(lines[-1].split(",")[1:]))
    f = _tiny_exp(d, csv_text="\n".join(lines) + "\n")
    return ["simulate", f, "--out", d / "out"], 2, ["GiB"]


def c_csv_last_t_1e9_diagnose(d):
    lines = (EXP_DIR / "p45.csv").read_text().splitlines()[:40]
    lines.append("1e9," + ",".join(lines[-1].split(",")[1:]))
    f = _tiny_exp(d, csv_text="\n".join(lines) + "\n")
    return ["diagnose", f, "--out", d / "out", "--quiet"], 2, ["GiB"]


def c_excluded_not_a_number(d):
    f = _tiny_exp(d, extra="excluded: {Thm: [[0, x]]}\n")
    return ["simulate", f, "--out", d / "out"], 2, ["excluded.Thm.0.1"]


def c_huge_csv_cell(d):
    lines = (EXP_DIR / "p45.csv").read_text().splitlines()[:20]
    lines[5] = "1" * 200_000 + "," + ",".join(lines[5].split(",")[1:])
    f = _tiny_exp(d, csv_text="\n".join(lines) + "\n")
    return ["simulate", f, "--out", d / "out"], 2, ["p45.csv", "row 6"]


def _csv_cell(d, cell):
    lines = (EXP_DIR / "p45.csv").read_text().splitlines()[:61]
    parts = lines[7].split(",")
    parts[2] = cell
    lines[7] = ",".join(parts)
    return _tiny_exp(d, csv_text="\n".join(lines) + "\n")


def c_csv_cell_1e308_diagnose(d):
    # finite, so it passed the loader; the diagnosis ran to the end and the figures raised an
    # OverflowError traceback (matplotlib's tick formatter)
    return ["diagnose", _csv_cell(d, "1e308"), "--out", d / "out", "--quiet"], 2, \
        ["p45.csv", "row 8", "'Thm'", "beyond"]


def c_csv_cell_with_underscore(d):
    # Python's float() reads "1_000" as 1000
    return ["simulate", _csv_cell(d, "1_000"), "--out", d / "out", "--no-figures"], 2, \
        ["p45.csv", "row 8", "non-numeric cell '1_000'"]


def c_diagnose_experiment_name_with_slash(d):
    # the name became part of a figure's file name: the run failed after the whole diagnosis
    # (exit 2 naming the staging folder's missing 'traces_00_../..' sub-folder)
    f = _tiny_exp(d)
    _w(f, f.read_text().replace("name: p45", "name: ../../a b/c"))
    assert "name: ../../a b/c" in f.read_text()
    return ["diagnose", f, "--out", d / "out", "--quiet"], 0, []


def c_diagnose_constant_channels(d):
    # every gap was inf; exit 0 with verdict [coulomb_friction, hub_damping] and "explained: true"
    lines = (EXP_DIR / "p45.csv").read_text().splitlines()[:61]
    rows = [r.split(",") for r in lines[1:]]
    for r in rows:
        r[2] = "0.25"                       # Thm flat
    f = _tiny_exp(d, csv_text="\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")
    return ["diagnose", f, "--out", d / "out", "--quiet"], 2, ["p45.yaml", "'data'", "column 'Thm'", "constant"]


def c_csv_only_t_va_diagnose(d):
    lines = (EXP_DIR / "p45.csv").read_text().splitlines()[:40]
    f = _tiny_exp(d, csv_text="\n".join(",".join(ln.split(",")[:2]) for ln in lines) + "\n")
    return ["diagnose", f, "--out", d / "out", "--quiet"], 2, ["no recorded output channel"]


def c_seed_negative_simulate(d):
    return ["simulate", _short_sim(d), "--out", d / "out", "--seed", "-1"], 2, ["--seed"]


def c_seed_negative_diagnose(d):
    return ["diagnose", _tiny_exp(d), "--out", d / "out", "--seed", "-1"], 2, ["--seed"]


def c_seed_negative_compare(d):
    return ["compare", _design(d, DESIGN.read_text()), "--out", d / "out", "--seed", "-1"], 2, ["--seed"]


def c_design_json_is_config(d):
    f = _design(d, "plant: experimental\nsolver_options: {max_iter: 3}\n")
    return ["design", f, "--json", f, "--quiet"], 2, ["overwrite the input"]


def c_simulate_experiment_is_config(d):
    f = _short_sim(d)
    return ["simulate", f, "--out", d, "--experiment", "sim", "--no-figures"], 2, ["overwrite the input"]


def c_data_escapes_folder(d):
    f = _tiny_exp(d / "x" / "y")
    _w(f, f.read_text().replace("data: p45.csv", "data: ../../../../etc/passwd"))
    return ["simulate", f, "--out", d / "out"], 2, ["outside the config's folder", "allow-outside-data"]


def c_data_absolute(d):
    f = _tiny_exp(d / "e")
    shutil.copy(f.with_suffix(".csv"), d / "elsewhere.csv")
    _w(f, f.read_text().replace("data: p45.csv", f"data: {d / 'elsewhere.csv'}"))
    return ["diagnose", f, "--out", d / "out"], 2, ["absolute path"]


def c_empty_config(d):
    return ["model", _design(d, "")], 2, ["empty document"]


def c_dashes_only_config(d):
    return ["simulate", _w(d / "s.yaml", "---\n"), "--out", d / "out"], 2, ["empty document"]


def c_duplicate_key(d):
    f = _design(d, "plant: experimental\nconstraints: {max_real: -2.5}\nconstraints: {max_real: 5}\n")
    return ["design", f, "--quiet"], 2, ["duplicate key 'constraints'"]


def c_max_real_positive(d):
    return ["design", _design(d, "plant: experimental\nconstraints: {max_real: 5}\n"), "--quiet"], 2, \
        ["constraints.max_real", "allow_nonnegative_max_real"]


def c_max_real_zero(d):
    return ["design", _design(d, "plant: experimental\nconstraints: {max_real: 0}\n"), "--quiet"], 2, \
        ["constraints.max_real"]


def c_diagnose_holdout_is_a_fit_experiment(d):
    # the held-out gap was silently the fit gap (exit 0)
    f = _tiny_exp(d)
    return ["diagnose", f, "--holdout", f, "--out", d / "out", "--quiet"], 2, ["--holdout", "given twice"]


def c_diagnose_fit_experiment_twice(d):
    f = _tiny_exp(d)
    return ["diagnose", f, d / "." / "p45.yaml", "--out", d / "out", "--quiet"], 2, ["given twice"]


def c_recording_noise_huge(d):
    # an OverflowError traceback from the noise model
    return ["diagnose", _tiny_exp(d), "--out", d / "out", "--recording-noise", "1e300"], 2, \
        ["--recording-noise", "<= 100"]


def c_recording_noise_nan(d):
    return ["diagnose", _tiny_exp(d), "--out", d / "out", "--recording-noise", "nan"], 2, ["--recording-noise"]


def c_formulation_bogus(d):
    f = _design(d, "plant: experimental\nsolver_options: {formulation: bogus}\n")
    return ["design", f, "--quiet"], 2, ["solver_options.formulation"]


def c_unknown_reference_option(d):
    f = _design(d, "plant: experimental\nsolver: reference\nsolver_options: {reference: {bogus: 1}}\n")
    return ["design", f, "--quiet"], 2, ["solver_options.reference.bogus"]


def c_every_sample_excluded(d):
    f = _tiny_exp(d, extra="excluded: {Thm: [[0, 1000]], ST1: [[0, 1000]], ST2: [[0, 1000]], ST3: [[0, 1000]]}\n")
    return ["diagnose", f, "--out", d / "out", "--quiet"], 2, ["every sample"]


def c_excluded_negative(d):
    f = _tiny_exp(d, extra="excluded: {Thm: [[-100, -1]]}\n")
    return ["diagnose", f, "--out", d / "out", "--quiet"], 2, ["excluded.Thm.0.0", ">= 0"]


def c_alias_bomb_notes(d):
    bomb = "a: &a [x,x,x,x,x,x,x,x,x]\n" + "".join(
        f"{n}: &{n} [{', '.join('*' + p for _ in range(9))}]\n" for p, n in zip("abcdefgh", "bcdefghi"))
    text = (EXP_DIR / "p45.yaml").read_text() + "notes:\n" + "".join("  " + ln + "\n" for ln in bomb.splitlines())
    f = _tiny_exp(d)
    _w(f, text)
    return ["simulate", f, "--out", d / "out"], 2, ["alias bomb"]


def c_alias_bomb_solver_options(d):
    bomb = "a: &a [x,x,x,x,x,x,x,x,x]\n" + "".join(
        f"{n}: &{n} [{', '.join('*' + p for _ in range(9))}]\n" for p, n in zip("abcdefgh", "bcdefghi"))
    f = _design(d, "plant: experimental\nsolver_options:\n" + "".join("  " + ln + "\n" for ln in bomb.splitlines()))
    return ["design", f, "--quiet"], 2, ["alias bomb"]


def c_multistart_huge(d):
    f = _design(d, "plant: experimental\nmultistart: {count: 1000000}\n")
    return ["design", f, "--quiet"], 2, ["multistart.count", "1000"]


def c_compare_starts_huge(d):
    return ["compare", _design(d, DESIGN.read_text()), "--out", d / "out", "--starts", "100000"], 2, ["--starts"]


def c_ist_bad_config_no_out(d):
    return ["ist", "--config", _w(d / "rig.yaml", "format: beamnlp-ist/1\ndata_dir: data\nbogus: 1\n"),
            "--out", d / "out"], 2, ["bogus"]


def c_robust_bad_config_no_out(d):
    return ["robust", "--config", _design(d, "plant: experimental\nconstraints: {max_real: 1}\n"),
            "--out", d / "out"], 2, ["max_real"]


def c_responses_bad_configs_no_out(d):
    (d / "thesis").mkdir()
    return ["responses", "--configs", d / "thesis", "--out", d / "out"], 2, ["not found"]


def c_minus_1e300_is_a_number(d):
    # YAML 1.2 floats: -1e300 is a number (the design then fails honestly, exit 1, or the
    # config is validated: here only the model of its plant runs)
    from beamnlp.design.problem import problem_from_config
    f = _design(d, "plant: experimental\nconstraints: {max_real: -1e300}\n")
    assert problem_from_config(f).max_real == -1e300
    return ["model", f], 0, []


def c_csv_with_bom(d):
    f = _tiny_exp(d)
    p = d / "p45.csv"
    p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    return ["simulate", f, "--out", d / "out", "--no-figures"], 0, []


def c_allow_outside_data(d):
    f = _tiny_exp(d / "e")
    shutil.copy(f.with_suffix(".csv"), d / "elsewhere.csv")
    _w(f, f.read_text().replace("data: p45.csv", f"data: {d / 'elsewhere.csv'}"))
    return ["simulate", f, "--out", d / "out", "--no-figures", "--allow-outside-data"], 0, []


CASES = {k[2:]: v for k, v in dict(globals()).items() if k.startswith("c_")}
NEEDS_MONKEYPATCH = {"unreadable_config", "diagnose_bad_out_before_work", "compare_bad_json_before_work"}


@pytest.mark.parametrize("case", sorted(CASES))
def test_issue17_case(case, tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    d = tmp_path / "w"
    d.mkdir()
    build = CASES[case]
    argv, rc, words = build(d, monkeypatch) if case in NEEDS_MONKEYPATCH else build(d)
    res = run_cli(argv, d, limit=120)
    assert res.rc == rc, f"{case}: rc {res.rc}\n{res.err}"
    for w in words:
        assert w in res.err, f"{case}: {w!r} not in\n{res.err}"
    if rc == 2:
        assert not (d / "out").exists()
    if case == "diagnose_experiment_name_with_slash":
        figs = sorted(p.name for p in (d / "out" / "figures").iterdir())
        assert "traces_00_______a_b_c.png" in figs, figs


def test_shipped_experiments_still_load():
    """The shipped experiments (shared/examples, results/ist/experiments) keep loading: their
    data files sit beside them."""
    from beamnlp.experiment import load_experiment
    files = sorted(SHARED.glob("examples/*/*.yaml")) + sorted((ROOT / "results" / "ist" / "experiments").rglob("*.yaml"))
    assert len(files) >= 4
    for f in files:
        e = load_experiment(f)
        assert len(e.t) > 10 and e.outputs


def test_alias_bomb_does_not_hang_in_a_fresh_process(tmp_path):
    """The alias bomb in a subprocess with a timeout (it used to grow to 6.2 GB)."""
    layers = "a: &a [lol,lol,lol,lol,lol,lol,lol,lol,lol]\n" + "".join(
        f"{n}: &{n} [{', '.join('*' + p for _ in range(9))}]\n" for p, n in zip("abcdefgh", "bcdefghi"))
    f = tmp_path / "bomb.yaml"
    f.write_text("plant: experimental\nnotes:\n" + "".join("  " + ln + "\n" for ln in layers.splitlines()))
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    p = subprocess.run([sys.executable, "-m", "beamnlp.cli", "model", str(f)], capture_output=True,
                       text=True, timeout=60, env=env)
    assert p.returncode == 2 and "alias bomb" in p.stderr and "Traceback" not in p.stderr


def test_failed_run_leaves_no_partial_report(tmp_path, monkeypatch):
    """An exception after some files are written: the target folder is not created and no
    staging folder is left (write to a temporary folder, rename at the end)."""
    import beamnlp.commands.simulate as sim
    monkeypatch.chdir(ROOT)
    f = _short_sim(tmp_path)

    def boom(*a, **k):
        raise RuntimeError("figure backend failed")
    monkeypatch.setattr(sim, "plot_response", boom)
    with pytest.raises(RuntimeError):
        from beamnlp.cli import main
        main(["simulate", str(f), "--out", str(tmp_path / "out")])
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if ".partial-" in p.name]


def test_staged_output_keeps_other_files(tmp_path, monkeypatch):
    """A second run into the same folder replaces its own files and leaves others alone."""
    monkeypatch.chdir(ROOT)
    f = _short_sim(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    res = run_cli(["simulate", f, "--out", out, "--no-figures"], tmp_path)
    assert res.rc == 0 and (out / "mine.txt").read_text() == "keep" and (out / "summary.json").is_file()


# ---------------------------------------------------------------- beamnlp ist, staged
RIG = ROOT / "configs" / "ist" / "rig.yaml"


def _reduced_ist(monkeypatch, keep_s: float = 14.0, nfev: int = 2):
    """``beamnlp ist`` made cheap: the runs cut at ``keep_s`` (the trim is 9 s), every fit
    capped at ``nfev`` evaluations, the diagnosis reduced to one effect without pairs (the
    full run is ``beamnlp ist --out results/ist``). The code paths that write are the real ones."""
    import functools
    from dataclasses import replace

    import beamnlp.reports.ist as rist
    import beamnlp.studies.ist as sist
    load = rist.ist.load_runs

    def short(d):
        return {n: replace(r, t=r.t[k], u=r.u[k], pot=r.pot[k], gauge=r.gauge[k])
                for n, r in load(d).items() for k in [r.t <= keep_s]}
    monkeypatch.setattr(rist.ist, "load_runs", short)
    for name in ("calibrate", "fit_input_model"):
        f = getattr(rist.ist, name)
        monkeypatch.setattr(rist.ist, name, functools.partial(f, max_nfev=nfev))
    monkeypatch.setattr(sist, "run_diagnosis", functools.partial(
        sist.run_diagnosis, include=("coulomb_friction",), pairs=False))
    return rist


def test_ist_failed_run_leaves_no_partial_report(tmp_path, monkeypatch):
    """``beamnlp ist`` fails after its JSON, experiments and plant are written (a figure call
    raises): --out is not created, no staging folder is left, the run does not end with 0."""
    rist = _reduced_ist(monkeypatch)
    monkeypatch.chdir(tmp_path)
    seen = {}

    def boom(out, *a, **k):
        seen["written"] = sorted(str(p.relative_to(out)) for p in Path(out).rglob("*") if p.is_file())
        seen["out"] = Path(out)
        raise RuntimeError("figure backend failed")
    monkeypatch.setattr(rist, "all_figures", boom)
    from beamnlp.cli import main
    with pytest.raises(RuntimeError, match="figure backend failed"):   # uncaught: exit 1
        main(["ist", "--config", str(RIG), "--out", "out", "--no-diagnosis"])
    # the failure came mid-run: a partial report existed, in the staging folder, not in --out
    assert {"calibration.json", "diagnosis.json", "plant_calibrated.yaml",
            "experiments/prbs.yaml"} <= set(seen["written"])
    assert ".partial-" in seen["out"].name and seen["out"].resolve().parent == tmp_path.resolve()
    assert not seen["out"].exists()
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if ".partial-" in p.name]


def test_ist_failed_rerun_keeps_the_previous_report(tmp_path, monkeypatch):
    """A failed run into a folder that holds an earlier report leaves that report as it was."""
    rist = _reduced_ist(monkeypatch)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "calibration.json").write_text("earlier\n")
    (out / "report.md").write_text("earlier\n")

    def boom(*a, **k):
        raise RuntimeError("report writer failed")
    monkeypatch.setattr(rist, "write_report", boom)
    from beamnlp.cli import main
    with pytest.raises(RuntimeError):
        main(["ist", "--config", str(RIG), "--out", "out", "--no-diagnosis"])
    assert sorted(p.name for p in out.iterdir()) == ["calibration.json", "report.md"]
    assert (out / "calibration.json").read_text() == (out / "report.md").read_text() == "earlier\n"
    assert not [p for p in tmp_path.iterdir() if ".partial-" in p.name]


def test_ist_staged_run_records_final_paths(tmp_path, monkeypatch):
    """Staged, ``beamnlp ist`` still records the paths under --out (as results/ist/diagnosis.json
    does: ``"source": "results/ist/experiments/prbs.yaml"``), never the staging folder's."""
    import json

    _reduced_ist(monkeypatch)
    monkeypatch.chdir(tmp_path)
    res = run_cli(["ist", "--config", RIG, "--out", "rig/out"], tmp_path, limit=240)
    assert res.rc in (0, 1), res.err          # capped fits may end "failed" (exit 1): still a report
    out = tmp_path / "rig" / "out"
    for p in out.rglob("*"):                  # no file names the staging folder
        if p.suffix in (".json", ".md", ".yaml", ".csv"):
            assert ".partial-" not in p.read_text(), p
    assert ".partial-" not in res.out + res.err
    rig = json.loads((out / "diagnosis.json").read_text())
    gen = json.loads((out / "diagnosis" / "beamnlp_diagnose.json").read_text())
    want = {"prbs": "rig/out/experiments/prbs.yaml", "saw": "rig/out/experiments/diagnosis/saw.yaml",
            "square": "rig/out/experiments/square.yaml"}
    for d in (rig, gen):
        assert {e["name"]: e["source"] for e in d["experiments"]} == want
    for src in want.values():                 # and they name the files that are there now
        assert (tmp_path / src).is_file()
    argv = rig["command"]
    assert argv[:2] == ["beamnlp", "diagnose"] and argv[2] == want["prbs"]
    assert argv[argv.index("--out") + 1] == "rig/out/diagnosis"
    assert argv[argv.index("--json") + 1] == "rig/out/diagnosis/beamnlp_diagnose.json"
    cal = json.loads((out / "calibration.json").read_text())
    assert cal["diagnosis"]["argv"] == argv
    assert "Command: `" + " ".join(argv) + "`" in (out / "report.md").read_text()


@pytest.mark.slow
def test_extreme_infeasible_config_prints_no_callback_tracebacks(tmp_path, monkeypatch, caplog, capfd):
    """hub_damping 1e300 drives the NLP to NaN: exit 1, no traceback from the CasADi callbacks,
    at most one line per callback family."""
    monkeypatch.chdir(ROOT)
    f = _design(tmp_path, "plant: {hub_damping: 1.0e300}\nconstraints: {max_real: -2.5}\n"
                          "objective: sensitivity\nsolver_options: {max_iter: 30}\n")
    caplog.set_level("WARNING", logger="beamnlp.design.nlp_callbacks")
    res = run_cli(["design", f, "--single", "--quiet"], tmp_path, limit=300)   # in this process
    assert res.rc == 1
    assert "Traceback" not in capfd.readouterr().err
    lines = [r for r in caplog.records if r.name == "beamnlp.design.nlp_callbacks"]
    assert 1 <= len(lines) <= 6, [r.getMessage() for r in lines]


def test_yaml_12_floats_and_strings_that_stay_strings():
    from beamnlp.config import parse_yaml
    d = parse_yaml("a: -1e300\nb: 1e9\nc: .5\nd: 1.0e9\ne: .\nf: 1e\ng: '1e9'\nh: 12\ni: .inf\nj: data.csv\n")
    assert d["a"] == -1e300 and d["b"] == 1e9 and d["c"] == 0.5 and d["d"] == 1e9
    assert d["e"] == "." and d["f"] == "1e" and d["g"] == "1e9" and d["j"] == "data.csv"
    assert d["h"] == 12 and isinstance(d["h"], int) and d["i"] == float("inf")
