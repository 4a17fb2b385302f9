"""The learning-curve PNG of a training run: both metrics per round, with their Wilson 95% intervals.

Left: the paper's action accuracy (held-out expert observations), closed-loop task success and the action
accuracy on the states the policy itself visits in those closed-loop episodes, against the number of
expert-labelled episodes; right: the training loss. Written atomically (a bare matplotlib Figure: no
display, no backend switch).
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence


def plot(history: Sequence[dict], path: str | os.PathLike, title: str | None = None) -> None:
    """history: metrics rows (`dagger.train`'s: episodes, action_accuracy(_lo/_hi), closed_loop_success(closed_loop_lo/
    _hi), on_policy_accuracy(on_policy_lo/_hi; absent in older runs), train_loss, beta); path: the PNG to write."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4))
    ax, ax_loss = fig.subplots(1, 2, gridspec_kw={"width_ratios": [3, 2]})
    x = [h["episodes"] for h in history]
    series = (("action_accuracy", "action_accuracy", "action accuracy (2 cm + gripper, held-out expert states)",
               "tab:blue", "o"),
              ("closed_loop_success", "closed_loop", "closed-loop task success", "tab:orange", "s"),
              ("on_policy_accuracy", "on_policy", "action accuracy on the policy's own states", "tab:purple", "^"))
    for key, ci, label, color, marker in series:
        pts = [(h["episodes"], h[key], h.get(ci + "_lo"), h.get(ci + "_hi")) for h in history if h.get(key) is not None]
        if not pts:
            continue
        xs, ys, lo, hi = zip(*pts)
        ax.plot(xs, ys, marker=marker, color=color, label=label)
        if all(v is not None for v in lo + hi):
            ax.fill_between(xs, lo, hi, color=color, alpha=0.15)
    for h in history:
        ax.annotate(f"r{h['round']}\nβ={h['beta']:.2f}", (h["episodes"], 0.02), fontsize=7, ha="center",
                    color="0.4")
    ax.set(xlabel="expert-labelled episodes (aggregate)", ylabel="rate", ylim=(0, 1.02),
           title=title or "BC (round 0) then DAgger rounds")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax_loss.plot(x, [h["train_loss"] for h in history], marker="o", color="tab:green")
    ax_loss.set(xlabel="expert-labelled episodes (aggregate)", ylabel="training loss (last epoch)", yscale="log",
                title="loss")
    ax_loss.grid(alpha=0.3)
    save_png(fig, path)


def save_png(fig, path: str | os.PathLike, dpi: int = 110) -> None:
    """Lay out and render a matplotlib Figure, then write the PNG atomically (every plot of the project). Plots
    build `matplotlib.figure.Figure` objects, never pyplot's, so they neither switch the caller's backend (a
    notebook keeps showing its own figures) nor stay registered in pyplot."""
    from mjx_visuomotor.data import atomic

    if fig.get_layout_engine() is None:
        fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    atomic.write_bytes(path, buf.getvalue())
