"""Property-based input safety: mutated design, simulate, experiment and rig files
and random CLI arguments through ``beamnlp``. Every input ends in exit 0, 1 or 2, with no
traceback, within a time limit, inputs byte-identical, nothing written on exit 2 (the
contract is checked by ``safety_harness.run_cli``).

CI runs the bounded "ci" profile (tests/conftest.py); ``pytest -m fuzz --hypothesis-profile
long`` runs more examples. Expensive solves are kept out: the design format goes through
``beamnlp model`` and the design command's validation (the solve is replaced by a stub),
simulations are capped at short durations, the rig format through ``ist``'s checks (the
study itself replaced by a stub).
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from safety_harness import ROOT, SHARED, run_cli

pytestmark = pytest.mark.fuzz

LEAVES = st.one_of(
    st.none(), st.booleans(),
    st.integers(min_value=-10**6, max_value=10**6),
    st.integers(min_value=-10**400, max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.sampled_from(["1e9", "-1e300", ".5", "abc", "", "../x", "/etc/passwd", "experimental",
                     "nan", "open_loop", "p45.csv", "plant.yaml", "bogus", "-1"]),
)
VALUES = st.recursive(LEAVES, lambda ch: st.lists(ch, max_size=3) | st.dictionaries(
    st.text(min_size=1, max_size=8), ch, max_size=3), max_leaves=6)

BOMB = "\n".join(["bomb:", "  a: &a [x,x,x,x,x,x,x,x,x]"] + [
    f"  {n}: &{n} [{', '.join('*' + p for _ in range(9))}]" for p, n in zip("abcdef", "bcdefg")]) + "\n"
TEXT_OPS = ("none", "bom", "latin1", "duplicate", "truncate", "bomb", "deep", "dashes", "empty")


def _paths(doc, prefix=()):
    out = [prefix] if prefix else []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, prefix + (i,))
    return out


def _mutate(doc, data):
    """One structural mutation of a parsed config: replace, delete, add a key, wrap in a list."""
    paths = _paths(doc)
    path = data.draw(st.sampled_from(paths)) if paths else ()
    op = data.draw(st.sampled_from(["replace", "replace", "delete", "add", "wrap"]))
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    key = path[-1] if path else None
    if op == "add" or key is None:
        tgt = parent if isinstance(parent, dict) else doc
        tgt[data.draw(st.text(min_size=1, max_size=8))] = data.draw(VALUES)
    elif op == "delete" and isinstance(parent, dict):
        del parent[key]
    elif op == "wrap":
        parent[key] = [parent[key]]
    else:
        parent[key] = data.draw(VALUES)
    return doc


def _text(doc, data) -> bytes:
    try:
        text = yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)
    except (ValueError, OverflowError):
        text = "plant: experimental\n"
    op = data.draw(st.sampled_from(TEXT_OPS))
    if op == "bom":
        return b"\xef\xbb\xbf" + text.encode()
    if op == "latin1":
        return ("# r\xe9glage \xb5\n" + text).encode("latin-1", errors="replace")
    if op == "duplicate":
        first = text.splitlines()[0] if text.strip() else "a: 1"
        return (text + first + "\n").encode()
    if op == "truncate":
        return text.encode()[:data.draw(st.integers(0, max(0, len(text) - 1)))]
    if op == "bomb":
        return (text + BOMB).encode()
    if op == "deep":
        return (text + "deep: " + "[" * 5000 + "]" * 5000 + "\n").encode()
    if op == "dashes":
        return b"---\n"
    if op == "empty":
        return b""
    return text.encode()


def _cap_sim(doc):
    """Keep simulations short (the bounds themselves are regression-tested)."""
    if not isinstance(doc, dict):
        return doc
    for k, cap in (("duration_s", 0.3), ("sample_rate_hz", 400.0), ("control_rate_hz", 1000.0)):
        v = doc.get(k)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and v == v and abs(v) > cap:
            doc[k] = cap
    integ = doc.get("integrator")
    if isinstance(integ, dict) and isinstance(integ.get("step_s"), (int, float)) and integ["step_s"] < 1e-3:
        integ["step_s"] = 1e-3
    return doc


def _workdir():
    return tempfile.TemporaryDirectory(prefix="fuzz17-")


def _fast_design(monkeypatch):
    import beamnlp.commands.design as design
    from beamnlp.design.problem import make_result

    def fake(p, **_):
        return make_result(p, p.start_vector(), solver=p.solver, status_hint="feasible", wall=0.0, iterations=0)
    # the input handling is under test, not the solver: both the --single solve and the default
    # multistart are replaced (the multistart used to run for real here, 40 s of the suite)
    monkeypatch.setattr(design, "solve", fake)
    monkeypatch.setattr(design, "multistart", fake)


@given(data=st.data(), which=st.sampled_from(["configs/experimental.yaml", "configs/sim/slew45.yaml",
                                              "configs/ist/plant.yaml", "configs/partial_min_pi.yaml"]))
def test_fuzz_model_on_mutated_configs(data, which, monkeypatch):
    monkeypatch.chdir(ROOT)
    doc = _mutate(yaml.safe_load((ROOT / which).read_text()), data)
    with _workdir() as d:
        d = Path(d)
        (d / "cfg.yaml").write_bytes(_text(doc, data))
        run_cli(["model", d / "cfg.yaml", "--json", d / "m.json"], d, limit=60)


@given(data=st.data())
def test_fuzz_design_format(data, monkeypatch):
    monkeypatch.chdir(ROOT)
    _fast_design(monkeypatch)
    doc = _mutate(yaml.safe_load((ROOT / "configs" / "experimental.yaml").read_text()), data)
    with _workdir() as d:
        d = Path(d)
        (d / "cfg.yaml").write_bytes(_text(doc, data))
        run_cli(["design", d / "cfg.yaml", "--json", d / "r.json", "--quiet"], d, limit=60)


@given(data=st.data())
def test_fuzz_simulate_format(data, monkeypatch):
    monkeypatch.chdir(ROOT)
    doc = _cap_sim(_mutate(_cap_sim(yaml.safe_load((ROOT / "configs" / "sim" / "slew45.yaml").read_text())), data))
    with _workdir() as d:
        d = Path(d)
        (d / "sim.yaml").write_bytes(_text(doc, data))
        run_cli(["simulate", d / "sim.yaml", "--out", d / "out", "--no-figures"], d, limit=60)


CSV_OPS = ("none", "cell", "header", "bom", "latin1", "long_cell", "swap", "last_t", "drop_col", "short")


def _csv(data) -> bytes:
    lines = (SHARED / "examples" / "nominal" / "p45.csv").read_text().splitlines()[:41]
    op = data.draw(st.sampled_from(CSV_OPS))
    rows = [ln.split(",") for ln in lines]
    if op == "cell":
        r, c = data.draw(st.integers(1, len(rows) - 1)), data.draw(st.integers(0, 5))
        rows[r][c] = data.draw(st.sampled_from(["nan", "inf", "abc", "", "1e400", "-0", "1,2"]) | st.text(max_size=6))
    elif op == "header":
        rows[0][data.draw(st.integers(0, 5))] = data.draw(st.sampled_from(["t", "Va", "X", " Thm", "ST9", ""]))
    elif op == "long_cell":
        rows[3][1] = "1" * data.draw(st.sampled_from([2000, 200_000]))
    elif op == "swap":
        rows[5], rows[6] = rows[6], rows[5]
    elif op == "last_t":
        rows[-1][0] = data.draw(st.sampled_from(["1e9", "1e5", "100"]))
    elif op == "drop_col":
        k = data.draw(st.integers(0, 5))
        rows = [r[:k] + r[k + 1:] for r in rows]
    elif op == "short":
        rows = rows[:data.draw(st.integers(0, 2))]
    text = "\n".join(",".join(r) for r in rows) + "\n"
    if op == "bom":
        return b"\xef\xbb\xbf" + text.encode()
    if op == "latin1":
        return text.replace("Thm", "Thm\xb5", 1).encode("latin-1")
    return text.encode()


@given(data=st.data(), yaml_too=st.booleans(), command=st.sampled_from(["simulate", "simulate", "diagnose"]))
def test_fuzz_experiment_format(data, yaml_too, command, monkeypatch):
    monkeypatch.chdir(ROOT)
    doc = yaml.safe_load((SHARED / "examples" / "nominal" / "p45.yaml").read_text())
    if yaml_too:
        doc = _mutate(doc, data)
    with _workdir() as d:
        d = Path(d)
        (d / "p45.yaml").write_bytes(_text(doc, data) if yaml_too else yaml.safe_dump(doc).encode())
        (d / "p45.csv").write_bytes(_csv(data))
        if command == "diagnose":
            # the diagnosis itself is replaced: this checks loading, validation and outputs
            import beamnlp.diagnosis.core as core
            monkeypatch.setattr(core, "diagnose", lambda *a, **k: (_ for _ in ()).throw(core.DiagnosisError("stub")))
            argv = ["diagnose", d / "p45.yaml", "--out", d / "out", "--quiet"]
        else:
            argv = ["simulate", d / "p45.yaml", "--out", d / "out", "--no-figures"]
        run_cli(argv, d, limit=60)


class _Reached(Exception):
    """The rig study's stub: the config passed every check."""


@given(data=st.data(), target=st.sampled_from(["rig", "plant"]))
def test_fuzz_rig_format(data, target, monkeypatch):
    monkeypatch.chdir(ROOT)
    import beamnlp.studies.ist as sist

    def stub(cfg, **k):
        raise _Reached()
    monkeypatch.setattr(sist, "run", stub)
    rig = yaml.safe_load((ROOT / "configs" / "ist" / "rig.yaml").read_text())
    rig["data_dir"] = str(ROOT / "configs" / "ist" / "data")
    plant = yaml.safe_load((ROOT / "configs" / "ist" / "plant.yaml").read_text())
    with _workdir() as d:
        d = Path(d)
        (d / "rig.yaml").write_bytes(_text(_mutate(rig, data), data) if target == "rig" else yaml.safe_dump(rig).encode())
        (d / "plant.yaml").write_bytes(_text(_mutate(plant, data), data) if target == "plant" else yaml.safe_dump(plant).encode())
        try:
            run_cli(["ist", "--config", d / "rig.yaml", "--out", d / "out"], d, limit=60)
        except _Reached:
            assert not (d / "out").exists() or (d / "out").is_dir()
        run_cli(["model", d / "plant.yaml"], d, limit=60)


def _path_kind(d: Path, kind: str, cfg: Path):
    return {"new": d / "new" / "x.json", "cfg": cfg, "dir": d, "file": d / "afile",
            "under_file": d / "afile" / "x", "dev_full": "/dev/full", "bad_ext": d / "x.xyz",
            "png": d / "f.png", "dotdot": d / ".." / "escape.json", "empty": ""}[kind]


KINDS = ["new", "cfg", "dir", "file", "under_file", "dev_full", "bad_ext", "png", "empty"]


@given(command=st.sampled_from(["model", "design", "simulate", "diagnose", "compare"]),
       json_kind=st.sampled_from(KINDS + [None]), out_kind=st.sampled_from(KINDS),
       extra=st.lists(st.sampled_from([["--seed", "-1"], ["--seed", "7"], ["--seed", "x"],
                                       ["--experiment", "a/b"], ["--experiment", ".."],
                                       ["--experiment", "run1"], ["--experiment", "sim"],
                                       ["--rootlocus", "RL"], ["--starts", "100000"], ["--starts", "1"],
                                       ["--recording-noise", "nan"], ["--recording-noise", "0.01"],
                                       ["--bogus"], ["--solver", "ipopt"]]), max_size=3))
def test_fuzz_cli_arguments(command, json_kind, out_kind, extra, monkeypatch):
    monkeypatch.chdir(ROOT)
    _fast_design(monkeypatch)
    import types

    import beamnlp.diagnosis.core as core
    import beamnlp.reports.compare as cmp_report
    import beamnlp.studies.compare as cmp_study
    monkeypatch.setattr(cmp_study, "run", lambda *a, **k: types.SimpleNamespace(passed=True, to_json=lambda: {"stub": True}))
    monkeypatch.setattr(cmp_report, "write", lambda res, out: [(Path(out).mkdir(parents=True, exist_ok=True),
                                                                (Path(out) / "report.md").write_text("stub"),
                                                                Path(out) / "report.md")[-1]])
    monkeypatch.setattr(core, "diagnose", lambda *a, **k: (_ for _ in ()).throw(core.DiagnosisError("stub")))
    with _workdir() as d:
        d = Path(d)
        monkeypatch.chdir(d)               # writes into the current folder are watched too
        (d / "afile").write_text("x")
        if command in ("model", "design", "compare"):
            cfg = d / "cfg.yaml"
            cfg.write_text((ROOT / "configs" / "experimental.yaml").read_text())
        elif command == "simulate":
            cfg = d / "sim.yaml"
            cfg.write_text((ROOT / "configs" / "sim" / "slew45.yaml").read_text().replace("duration_s: 10.0", "duration_s: 0.2"))
        else:
            cfg = d / "p45.yaml"
            shutil.copy(SHARED / "examples" / "nominal" / "p45.yaml", cfg)
            (d / "p45.csv").write_text("\n".join((SHARED / "examples" / "nominal" / "p45.csv").read_text().splitlines()[:41]) + "\n")
        argv = [command, cfg]
        if command in ("simulate", "diagnose", "compare"):
            argv += ["--out", _path_kind(d, out_kind, cfg)]
        if json_kind is not None:
            argv += ["--json", _path_kind(d, json_kind, cfg)]
        for e in extra:
            argv += [str(_path_kind(d, out_kind, cfg)) if x == "RL" else x for x in e]
        if command == "simulate":
            argv.append("--no-figures")
        # "afile" stands for a previous result: a file output may replace it (never an input)
        run_cli(argv, d, limit=60, outputs=[d / "afile"])
