"""Shared test set-up: deterministic hypothesis (fixed seeds), no deadlines (jit compiles)."""
from hypothesis import settings

settings.register_profile("psmc", deadline=None, derandomize=True, print_blob=True)
settings.load_profile("psmc")
