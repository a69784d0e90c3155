"""The performance harness of ``python -m bench perf`` (one component, several files).

- ``harness``: the run (sections, profiles, ``add_arguments`` / ``main`` for ``python -m bench perf``);
- ``limit``: psmc against the N x P propagations alone (paper.md Appendix I's limit);
- ``timing``: warm, compile-excluded, interleaved medians;
- ``torch_reference``: an eager PyTorch Algorithm A1, a comparison point;
- ``particles``: Power-SMC as a ``particles`` FeynmanKac model, a comparison point;
- ``torch_bridge``: what the torch policy bridge costs per chunk;
- ``report``: the markdown report and PNG plots from ``perf.json``.

Measured figures and how to read them: docs/performance.md.
"""
from bench.perf.harness import DESCRIPTION, PROFILES, SECTIONS, PerfEnv, add_arguments, main, run

__all__ = ["DESCRIPTION", "PROFILES", "SECTIONS", "PerfEnv", "add_arguments", "main", "run"]
