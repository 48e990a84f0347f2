"""The figures of a case: states (paper Figs. 1, 3) and input (Figs. 2, 4), written atomically."""
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _save(fig, path):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.png")
    try:
        fig.savefig(tmp, dpi=110, metadata={"Software": None})
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if tmp.exists():
            tmp.unlink()
    return path


def _finish(fig, ax, path, ylabel, title):
    ax.set_xlabel("t")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def states_figure(path, title, runs, reference, extra=None):
    """``runs``: ``{label: {"time", "w1", "w2"}}``; ``reference``: continuous-time dict
    drawn dashed; ``extra``: ``{label: dict}`` drawn dotted (e.g. the paper's law)."""
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    colors = {"w1": "tab:blue", "w2": "tab:orange"}
    for i, (label, r) in enumerate(runs.items()):
        for var in ("w1", "w2"):
            ax.plot(r["time"], r[var], color=colors[var], alpha=1.0 if i == 0 else 0.55,
                    lw=1.6 if i == 0 else 1.2, label=f"{var} ({label})" if len(runs) > 1 else var)
    for var in ("w1", "w2"):
        ax.plot(reference["time"], reference[var], "--", color="k", lw=0.9,
                label="continuous reference" if var == "w1" else None)
    for label, r in (extra or {}).items():
        for var in ("w1", "w2"):
            ax.plot(r["time"], r[var], ":", color=colors[var], lw=1.4,
                    label=f"{var} ({label})")
    return _finish(fig, ax, path, "w1, w2", title)


def input_figure(path, title, runs, reference, extra=None):
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    for i, (label, r) in enumerate(runs.items()):
        ax.plot(r["time"], r["u"], color="tab:green" if i == 0 else "tab:red",
                lw=1.6 if i == 0 else 1.2, label=f"u ({label})" if len(runs) > 1 else "u")
    ax.plot(reference["time"], reference["u"], "--", color="k", lw=0.9, label="continuous reference")
    for label, r in (extra or {}).items():
        ax.plot(r["time"], r["u"], ":", color="tab:purple", lw=1.4, label=f"u ({label})")
    return _finish(fig, ax, path, "u", title)
