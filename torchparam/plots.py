"""Figure-1 and Figure-2 style pictures of recorded runs (matplotlib, no display needed)."""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

#: matplotlib's ``tab10`` cycle, spelled out so that importing this module needs no matplotlib.
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
          "#17becf")


def _pyplot():
    """``matplotlib.pyplot``, imported when a figure is first drawn (0.3-0.5 s), on Agg unless already set up."""
    if "matplotlib.pyplot" not in sys.modules:
        import matplotlib

        matplotlib.use("Agg")  # no display needed; a session that chose its backend keeps it
    import matplotlib.pyplot as plt

    return plt


def switch_steps(optimal_action: np.ndarray, optimal_param: np.ndarray) -> list[int]:
    """Steps at which the optimal tuple changes."""
    change = (np.diff(optimal_action) != 0) | (np.diff(optimal_param) != 0)
    return (np.flatnonzero(change) + 1).tolist()


def _mark_switches(ax, switches: Sequence[int]) -> None:
    for s in switches:
        ax.axvline(s, color="0.6", lw=0.8, ls="--", zorder=0)


#: The per-run quantities :func:`run_figure` draws (besides engagement or reward).
RUN_FIGURE_NEEDS = ("action", "param", "theta", "prob", "beta", "sigma")


def run_figure(arrays: Mapping[str, np.ndarray], run: int = 0, title: str = "",
               means: Mapping[str, np.ndarray] | None = None):
    """A Figure-1-style picture of one run: engagement, parameters, action choice, exploration.

    Args:
        arrays: the contents of ``metrics.npz``.
        run: which run's parameters and choices to draw (engagement also shows the mean over runs).
        title: figure title.
        means: per-step means over runs ``[1, T, ...]`` already at hand (``Recorder.means``), so the
            large per-run arrays need not be read in full.

    Returns:
        A matplotlib figure.
    """
    eng = arrays.get("engagement", arrays["reward"])
    steps = np.arange(eng.shape[1])
    has_schedule = "optimal_action" in arrays
    switches = switch_steps(arrays["optimal_action"], arrays["optimal_param"]) if has_schedule else []
    featured = sorted(set(arrays["optimal_action"].tolist())) if has_schedule else list(range(arrays["prob"].shape[2]))
    plt = _pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True, height_ratios=[1.2, 1.5, 1, 1])

    ax = axes[0]
    label = "engagement" if "engagement" in arrays else "reward"
    def mean_of(name: str) -> np.ndarray:
        if means is not None and name in means:
            return np.asarray(means[name][0])[: eng.shape[1]]
        return np.nanmean(arrays[name], 0)

    if eng.shape[0] > 1:
        mean, sd = mean_of("engagement" if "engagement" in arrays else "reward"), np.nanstd(eng, 0)
        ax.fill_between(steps, mean - sd, mean + sd, color="C3", alpha=0.2, lw=0)
        ax.plot(steps, mean, color="C3", lw=1.2, label=f"mean of {eng.shape[0]} runs")
    ax.plot(steps, eng[run], color="k", lw=0.6, label=f"run {run}")
    ax.set_ylabel(label)
    if label == "engagement":
        ax.set_ylim(0, 10.2)
    ax.legend(loc="best", fontsize=8)  # where it hides least: curves can sit low (a run that never scores)

    ax = axes[1]
    action, param = arrays["action"][run], arrays["param"][run]
    param = param if param.ndim == 1 else param[:, 0]
    theta = arrays["theta"][run]
    theta = theta if theta.ndim == 2 else theta[..., 0]
    for k in featured:
        c = COLORS[k % len(COLORS)]
        chosen = action == k
        ax.scatter(steps[chosen], param[chosen], s=3, color=c, alpha=0.5, lw=0)
        ax.plot(steps, theta[:, k], color=c, lw=1.5, label=f"theta a{k + 1}")
    if has_schedule:
        ax.step(steps, arrays["optimal_param"], where="post", color="k", lw=0.8, ls=":", label="mu*")
    ax.set_ylabel("parameter")
    ax.legend(loc="upper right", fontsize=8, ncol=len(featured) + 1)

    ax = axes[2]
    prob = mean_of("prob")
    for k in range(prob.shape[1]):
        lw, alpha = (1.5, 1.0) if k in featured else (0.7, 0.5)
        ax.plot(steps, prob[:, k], color=COLORS[k % len(COLORS)], lw=lw, alpha=alpha, label=f"a{k + 1}")
    ax.set_ylabel("P(action)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="upper right", fontsize=7, ncol=prob.shape[1])

    ax = axes[3]
    ax.plot(steps, mean_of("beta"), color="C0", lw=1.2)
    ax.set_ylabel("beta", color="C0")
    ax2 = ax.twinx()
    sigma = mean_of("sigma")
    ax2.plot(steps, sigma.reshape(len(steps), -1)[:, 0], color="C1", lw=1.2)
    ax2.set_ylabel("sigma", color="C1")
    ax.set_xlabel("step")
    for a in axes:
        _mark_switches(a, switches)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def comparison_figure(curves: Mapping[str, np.ndarray], switches: Sequence[int] = (), ylabel: str = "engagement"):
    """A Figure-2-style picture: mean +- sd over runs of one ``[R, T]`` curve per model."""
    fig, ax = _pyplot().subplots(figsize=(10, 4))
    for i, (name, curve) in enumerate(curves.items()):
        steps = np.arange(curve.shape[1])
        mean, sd = np.nanmean(curve, 0), np.nanstd(curve, 0)
        ax.fill_between(steps, mean - sd, mean + sd, color=COLORS[i % len(COLORS)], alpha=0.2, lw=0)
        ax.plot(steps, mean, color=COLORS[i % len(COLORS)], lw=1.2, label=f"{name} (n={curve.shape[0]})")
    _mark_switches(ax, switches)
    ax.set_xlabel("step")
    ax.set_ylabel(ylabel)
    ax.legend(loc="lower right")
    fig.tight_layout()
    return fig


def sample_sd(values: np.ndarray) -> np.ndarray:
    """The sd over runs (axis 0) with ddof 1, as docs/BENCHMARKS.md reports it; 0 for a single run."""
    return values.std(0, ddof=1) if values.shape[0] > 1 else np.zeros(values.shape[1:])


def eval_curve_figure(rows: Mapping[str, Mapping], ylabel: str = "greedy success"):
    """Learning curves of deep benchmarks, drawn from the rows a benchmark table keeps.

    Each row holds ``steps``, ``mean`` and ``sd`` over its ``runs`` (the sample sd), and optionally the final
    evaluation as ``final_step``, ``final_mean`` and ``final_sd``: drawing from these numbers, not from the
    runs, lets a figure be redrawn from its JSON after the run directories are gone. The final evaluation is
    an open marker apart from the curve because it plays more episodes than a curve point; each label's
    marker sits a little further right of its step, so that equal steps do not hide each other.
    """
    fig, ax = _pyplot().subplots(figsize=(8, 4))
    shift = 0.012 * max(max(r["steps"]) for r in rows.values()) if rows else 0.0
    for i, (name, r) in enumerate(rows.items()):
        color = COLORS[i % len(COLORS)]
        steps, mean, sd = (np.asarray(r[k], dtype=float) for k in ("steps", "mean", "sd"))
        ax.fill_between(steps, mean - sd, mean + sd, color=color, alpha=0.12, lw=0)
        ax.plot(steps, mean, color=color, lw=1.4, marker="o", ms=3, label=f"{name} (n={r['runs']})")
        if "final_mean" in r:
            ax.errorbar([r["final_step"] + (i + 1) * shift], [r["final_mean"]], yerr=[r["final_sd"]], color=color,
                        marker="o", mfc="white", ms=6, capsize=3, lw=1)
    ax.set_xlabel("training steps per run")
    ax.set_ylabel(ylabel)
    ax.legend(loc="best", fontsize=8)  # where it hides least: curves can sit low (a run that never scores)
    fig.tight_layout()
    return fig


def save(fig, path: Path) -> None:
    """Save a figure as PNG and release it."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
