"""Test-wide settings."""

from hypothesis import settings

# Property tests draw the same examples on every run, so a CI result never
# depends on luck; the examples themselves are still hypothesis's search.
settings.register_profile("deterministic", derandomize=True, deadline=None)
settings.load_profile("deterministic")
