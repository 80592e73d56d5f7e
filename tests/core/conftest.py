"""Hypothesis settings for the formal-core tests: no deadline (CI machines are shared and slow),
derandomised so that a CI run is reproducible, no example database written into the checkout."""

from hypothesis import HealthCheck, settings

settings.register_profile(
    "core",
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.load_profile("core")
