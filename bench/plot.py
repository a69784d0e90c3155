"""PNG plot: each metric per split (training, each OOD axis, OOD average) and method, with the
95% bootstrap intervals as error bars. Uses matplotlib's non-interactive Agg backend."""
from __future__ import annotations

import numpy as np

from bench.metrics import METRIC_LABELS, METRICS
from bench.names import method_label
from bench.summary import Summary
from bench.tables import split_label
from policies.atomic import atomic_open


def plot_summary(summary: Summary, path: str, title: str = "") -> str:
    """Writes the plot to ``path`` (atomically: tmp file then rename) and returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    splits = [(split_label(k), summary.values(k)) for k in summary.split_keys()]
    methods = summary.methods
    width = 0.8 / max(len(methods), 1)
    fig, axs = plt.subplots(2, 2, figsize=(4.0 + 1.6 * len(splits), 8.0))
    x = np.arange(len(splits))
    for ax, metric in zip(axs.ravel(), METRICS):
        for i, m in enumerate(methods):
            ests = [by_m.get(m, {}).get(metric) for _, by_m in splits]
            vals = np.array([e.value if e else np.nan for e in ests])
            lo = np.array([e.value - e.low if e else 0.0 for e in ests])
            hi = np.array([e.high - e.value if e else 0.0 for e in ests])
            ax.bar(x + (i - (len(methods) - 1) / 2) * width, vals, width, yerr=[lo, hi], capsize=2,
                   label=method_label(m))
        ax.set_xticks(x, [s.replace(" (", "\n(") for s, _ in splits], fontsize=8)
        ax.set_title(METRIC_LABELS[metric])
        if metric.startswith("success"):
            ax.set_ylim(0.0, 1.05)
        ax.grid(axis="y", alpha=0.3)
    axs[0, 0].legend(fontsize=8)
    return save_figure(fig, path, title, dpi=110)


def save_figure(fig, path: str, title: str, dpi: int) -> str:
    """Titles, lays out and writes ``fig`` to ``path`` atomically (a reader never sees half a PNG); closes it."""
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_open(path, "wb") as f:
        fig.savefig(f, dpi=dpi, format="png")
    plt.close(fig)
    return path
