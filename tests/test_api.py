"""The public API: the layers' __all__, the README's snippet, named-gain errors, PI diagnostics."""
import contextlib
import importlib
import io
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

import beamnlp
from beamnlp.loop import ClosedLoop, GainNameError, Structure
from beamnlp.plant import preset
from beamnlp.spectral import NonFinitePIWarning, analyse

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["beamnlp", "beamnlp.plant", "beamnlp.loop", "beamnlp.spectral", "beamnlp.design",
            "beamnlp.sim", "beamnlp.diagnosis"]


@pytest.mark.parametrize("name", PACKAGES)
def test_every_exported_name_resolves_and_is_documented(name):
    mod = importlib.import_module(name)
    assert mod.__all__ and len(set(mod.__all__)) == len(mod.__all__)
    doc = mod.__doc__ or ""
    for n in mod.__all__:
        obj = getattr(mod, n)
        assert n in doc or n.startswith("__"), f"{name}.{n} is not described in the package docstring"
        if callable(obj):
            assert (obj.__doc__ or "").strip(), f"{name}.{n} has no docstring"


def _readme_snippet() -> str:
    text = (ROOT / "README.md").read_text()
    # the snippet announced as the one this test runs
    m = re.search(r"tests/test_api\.py.*?```python\n(.*?)```", text, flags=re.S)
    assert m, "README: the Python snippet after the mention of tests/test_api.py"
    return m.group(1)


def test_the_readme_snippet_prints_a_finite_pi_for_a_stable_controller():
    ns = {}
    out = io.StringIO()
    with warnings.catch_warnings():
        warnings.simplefilter("error", NonFinitePIWarning)
        with contextlib.redirect_stdout(out):
            exec(compile(_readme_snippet(), "README.md", "exec"), ns)
    m = re.search(r"PI = (\S+)", out.getvalue())
    assert m and np.isfinite(float(m.group(1))), out.getvalue()
    # independently: the eigenvalues of A(G) from the returned gains
    lam = np.linalg.eigvals(ns["loop"].A(ns["G"]))
    assert lam.real.max() <= -2.5 + 1e-6
    assert np.isclose(float(m.group(1)), ns["sens"].pi, rtol=1e-2)
    assert np.isfinite(ns["sens"].grad).all()


def test_the_old_snippet_gains_warn_with_the_cause():
    loop = ClosedLoop(preset("experimental"), Structure.named("full"))
    G = loop.gains_vector({"G_sys": 5.064, "G_th": 0.1036, "G_ST1": 5.846, "G_est_th": 4.5})
    with pytest.warns(NonFinitePIWarning) as rec:
        spec, der, sens = analyse(loop, G)
    assert not np.isfinite(sens.pi)
    msg = str(rec[0].message)
    assert "repeated eigenvalues" in msg and "G_est_ST2, G_est_ST3" in msg
    assert sens.reason in msg


def test_a_finite_pi_is_silent():
    loop = ClosedLoop(preset("experimental"), Structure.named("position"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        spec, der, sens = analyse(loop, loop.gains_vector({"G_th": 1.8}))
    assert np.isfinite(sens.pi) and sens.reason is None and spec.max_real < 0


def test_a_wrong_gain_name_lists_the_valid_ones():
    loop = ClosedLoop(preset("experimental"), Structure.named("partial"))
    with pytest.raises(KeyError) as exc:
        loop.gains_vector({"G_ST2dot": 1.0})
    assert isinstance(exc.value, GainNameError) and isinstance(exc.value, ValueError)
    assert str(exc.value) == ("unknown gain 'G_ST2dot'; valid: G_sys, G_th, G_ST1, G_ST2, G_ST3, "
                              "G_thdot, G_est_th")


def test_wrong_structure_and_preset_names_list_the_valid_ones():
    with pytest.raises(KeyError, match="valid: full, partial, position"):
        Structure.named("parital")
    with pytest.raises(KeyError, match="valid: experimental, example"):
        preset("experimantal")


def test_configs_path_is_absolute_and_refuses_escapes():
    p = beamnlp.configs_path("experimental.yaml")
    assert p.is_absolute() and p.is_file()
    assert beamnlp.configs_path("ist/rig.yaml").is_file()
    with pytest.raises(ValueError):
        beamnlp.configs_path("../pyproject.toml")
