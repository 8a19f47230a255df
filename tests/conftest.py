import os

os.environ.setdefault("MPLBACKEND", "Agg")

from hypothesis import HealthCheck, settings  # noqa: E402

# Hypothesis profiles (docs/input_safety.md): "ci" is the default, bounded so that the whole
# fuzz suite adds well under a minute; `pytest -m fuzz --hypothesis-profile long` runs more.
_COMMON = dict(deadline=None, derandomize=False, print_blob=True,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                      HealthCheck.function_scoped_fixture,
                                      HealthCheck.filter_too_much])
settings.register_profile("ci", max_examples=12, derandomize=True, **{k: v for k, v in _COMMON.items()
                                                                      if k != "derandomize"})
settings.register_profile("long", max_examples=300, **_COMMON)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
