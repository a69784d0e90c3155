"""Closed-loop evaluation of chunk planners (paper.md 4.1, E, F): runner, methods, metrics,
bootstrap intervals, tables in the paper's layout, plots, resumable per-episode storage.

Run ``python -m bench --help`` for the runs (subcommands); ``bench/__main__.py`` documents how a
subcommand module plugs in. Importing this package imports nothing heavy (no jax, no worlds).
"""
