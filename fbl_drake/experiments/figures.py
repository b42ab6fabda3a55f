"""Figures of a run: the learning curve and the tracking plot (the paper's Fig. 2a)."""

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from fbl_drake.diagrams.tracking_diagram import TrackingResult  # noqa: E402


def plot_learning_curve(
    history: Sequence[Mapping[str, float]], nominal_loss: float, path: str | Path, title: str = ""
) -> Path:
    """Normalised loss per epoch: the training batches (with exploration) and, where it
    was computed, the held-out set."""
    path = Path(path)
    fig, ax = plt.subplots(figsize=(6, 4))
    epochs = [h["epoch"] for h in history]
    ax.semilogy(
        epochs,
        [h["batch_loss"] / nominal_loss for h in history],
        label="training batch (before the update, with noise)",
    )
    held = [(h["epoch"], h["heldout_normalised"]) for h in history if "heldout_normalised" in h]
    if held:
        ax.semilogy(*zip(*held, strict=True), "o-", label="held-out")
    ax.axhline(1.0, color="gray", ls="--", lw=1, label="nominal")
    ax.set_xlabel("epoch")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_ylabel("normalised loss  l / l_nominal")
    ax.set_title(title or "learning curve")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize=8, framealpha=0.8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_tracking(results: Mapping[str, TrackingResult], path: str | Path, title: str = "") -> Path:
    """Desired and actual outputs of each controller, one panel per output."""
    path = Path(path)
    first = next(iter(results.values()))
    q = first.y_desired.shape[1]
    fig, axes = plt.subplots(q, 1, figsize=(7, 2.6 * q), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:, 0]):
        ax.plot(first.times, first.y_desired[:, j], "k--", lw=1.5, label="desired")
        for name, result in results.items():
            label = (
                f"{name} (RMS {result.rms_error:.3g})"
                if not result.diverged
                else f"{name} (diverged)"
            )
            ax.plot(result.times, result.y[:, j], label=label)
        lim = 3 * max(1.0, float(abs(first.y_desired[:, j]).max()))
        ax.set_ylim(-lim, lim)
        ax.set_ylabel(f"y{j + 1} [rad]")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[0, 0].set_title(title or "tracking")
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
