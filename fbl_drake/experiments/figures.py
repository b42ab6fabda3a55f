"""Figures of a run: the learning curve, the tracking plots (the paper's Fig. 2a, 3a) and
the tracking error over time (its Fig. 2b)."""

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from fbl_drake.diagrams.tracking_diagram import TrackingResult  # noqa: E402

#: How a controller's curve is drawn beyond matplotlib's colour cycle: the desired linear
#: system (``linear``, the floor of every controller) dotted grey, as in the paper's Fig. 2b.
LINE_STYLES = {"linear": {"color": "0.35", "ls": ":", "lw": 1.6}}
#: Legend names where the result's key is terse.
LINE_NAMES = {"linear": "desired linear system"}


def _name(name: str) -> str:
    return LINE_NAMES.get(name, name)


def plot_learning_curve(
    history: Sequence[Mapping[str, float]],
    nominal_loss: float,
    path: str | Path,
    title: str = "",
    reference: str = "nominal",
) -> Path:
    """Normalised loss per epoch: the training batches (with exploration) and, where it
    was computed, the held-out set; ``reference`` names what ``nominal_loss`` is (a robot
    run has no held-out nominal loss: its first epoch's batch)."""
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
    ax.axhline(1.0, color="gray", ls="--", lw=1, label=reference)
    ax.set_xlabel("epoch")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_ylabel(f"normalised loss  l / l({reference})")
    ax.set_title(title or "learning curve")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize=8, framealpha=0.8)
    return _saved(fig, path)


def _label(name: str, result: TrackingResult) -> str:
    if result.diverged:
        return f"{_name(name)} (diverged)"
    if result.stop is not None:
        return f"{_name(name)} (stopped at t = {result.stop.time:.3g} s: {result.stop.name})"
    return f"{_name(name)} (RMS {result.rms_error:.3g})"


def plot_tracking(
    results: Mapping[str, TrackingResult],
    path: str | Path,
    title: str = "",
    output_labels: Sequence[str] | None = None,
    internal_states: Sequence[tuple[int, str]] = (),
) -> Path:
    """Desired and actual outputs of each controller, one panel per output, then one
    panel per internal state ``(index, label)`` of an underactuated plant (the runs that
    report internal states: not the desired linear system, whose state is xi); the folder
    of ``path`` is made if missing."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    first = next(iter(results.values()))
    q = first.y_desired.shape[1]
    rows = q + len(internal_states)
    fig, axes = plt.subplots(rows, 1, figsize=(7, 2.6 * rows), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:q, 0]):
        ax.plot(first.times, first.y_desired[:, j], "k--", lw=1.5, label="desired")
        for name, result in results.items():
            label = _label(name, result)
            ax.plot(result.times, result.y[:, j], label=label, **LINE_STYLES.get(name, {}))
        low, high = float(first.y_desired[:, j].min()), float(first.y_desired[:, j].max())
        pad = max(high - low, 1.0)  # room for a controller that leaves the reference
        ax.set_ylim(low - pad, high + pad)
        ax.set_ylabel(output_labels[j] if output_labels else f"y{j + 1}")
        ax.grid(True, alpha=0.3)
    for (index, label), ax in zip(internal_states, axes[q:, 0], strict=True):
        for name, result in results.items():
            if result.internal_ranges is not None and result.x is not None:
                ax.plot(result.times, result.x[:, index], **LINE_STYLES.get(name, {}))
            else:
                ax.plot([], [])  # keep each controller's colour
        ax.set_ylabel(f"{label} (internal)")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[0, 0].set_title(title or "tracking")
    axes[-1, 0].set_xlabel("t [s]")
    return _saved(fig, path)


def plot_tracking_3d(
    results: Mapping[str, TrackingResult],
    path: str | Path,
    title: str = "",
    position_outputs: Sequence[int] = (0, 1, 2),
    min_span: float = 1.0,
) -> Path:
    """3-D paths of the desired and each controller's position (the paper's Fig. 3a); a
    diverged run is drawn up to where it was stopped, within the desired path's box (each
    side at least ``min_span`` m, half of it again as margin)."""
    path = Path(path)
    first = next(iter(results.values()))
    i, j, k = position_outputs
    fig = plt.figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    desired = first.y_desired
    ax.plot(desired[:, i], desired[:, j], desired[:, k], "k--", lw=1.5, label="desired")
    low, high = desired[:, [i, j, k]].min(0), desired[:, [i, j, k]].max(0)
    margin = 0.5 * np.maximum(high - low, min_span)
    for name, result in results.items():
        y = result.y[:, [i, j, k]]
        inside = np.all((y >= low - margin) & (y <= high + margin), axis=1)
        shown = y[: int(np.argmin(inside)) if not inside.all() else len(y)]
        label = (
            f"{_name(name)} (diverged)"
            if result.diverged
            else f"{_name(name)} (RMS {result.rms_error:.3g} m)"
        )
        style = {"lw": 1.2, **LINE_STYLES.get(name, {})}
        ax.plot(shown[:, 0], shown[:, 1], shown[:, 2], label=label, **style)
    ax.set_xlim(low[0] - margin[0], high[0] + margin[0])
    ax.set_ylim(low[1] - margin[1], high[1] + margin[1])
    ax.set_zlim(low[2] - margin[2], high[2] + margin[2])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title or "tracking")
    ax.legend(fontsize=8, loc="upper left")
    return _saved(fig, path)


def plot_tracking_error(
    results: Mapping[str, TrackingResult],
    path: str | Path,
    title: str = "",
    outputs: Sequence[int] | None = None,
    period: float | None = None,
) -> Path:
    """||y - y_desired||_2 over time for each controller on one plot, its total (the time
    integral) in the legend (the paper's Fig. 2b); with ``period`` (a square wave's), a
    second panel gives each controller's total per period."""
    path = Path(path)
    scored = None if outputs is None else tuple(outputs)
    rows = 2 if period else 1
    fig, axes = plt.subplots(rows, 1, figsize=(7, 3.2 * rows), squeeze=False)
    ax = axes[0, 0]
    for name, result in results.items():
        total = result.total_l2_error(scored)
        label = f"{_name(name)} (total {total:.3g})"
        if result.diverged or result.stopped:
            label = _label(name, result)
        ax.plot(result.times, result.error_norms(scored), label=label, **LINE_STYLES.get(name, {}))
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("||y - y_d||_2")
    ax.set_title(title or "tracking error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    if period:
        ax = axes[1, 0]
        end = max(float(r.times[-1]) for r in results.values() if len(r.times))
        count = max(1, int(np.ceil(end / period - 1e-9)))  # a last lone sample is no period
        width = 0.8 / max(len(results), 1)
        for i, (name, result) in enumerate(results.items()):
            totals = [
                result.total_l2_error(scored, k * period, (k + 1) * period) for k in range(count)
            ]
            shown = [t if np.isfinite(t) else np.nan for t in totals]
            ax.bar(
                np.arange(count) + (i - (len(results) - 1) / 2) * width,
                shown,
                width,
                label=_name(name),
                **({"color": LINE_STYLES[name]["color"]} if name in LINE_STYLES else {}),
            )
        ax.set_xticks(np.arange(count), [f"{k + 1}" for k in range(count)])
        ax.set_xlabel(f"square-wave period ({period:g} s each)")
        ax.set_ylabel("total l2 error per period")
        ax.set_yscale("log")
        ax.grid(True, axis="y", which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    return _saved(fig, path)


def plot_intervention(
    times: np.ndarray,
    q: np.ndarray,
    u_law: np.ndarray,
    u_sent: np.ndarray,
    intervened: np.ndarray,
    limits: tuple[float, float],
    margin: float,
    path: str | Path,
    joint: str,
) -> Path:
    """The safety filter at work on one joint: its position against its limits (and the
    filter's bound, the limits less ``margin``), and the law's command beside the one
    sent, with the steps the filter replaced marked; over the whole run (left) and over
    the second around the replaced step where the joint came nearest a limit (right)."""
    path = Path(path)
    fig, axes = plt.subplots(2, 2, figsize=(11, 5.5), sharex="col")
    marked = np.flatnonzero(intervened)
    gap = np.minimum(np.abs(q - limits[0]), np.abs(q - limits[1]))
    focus = marked[np.argmin(gap[marked])] if len(marked) else int(np.argmin(gap))
    window = np.abs(times - times[focus]) <= 0.5
    for column, shown in enumerate((np.ones(len(times), bool), window)):
        top, bottom = axes[0, column], axes[1, column]
        t = times[shown]
        top.plot(t, q[shown], label=f"{joint} position")
        for value, label in ((limits[0], "joint limit"), (limits[1], None)):
            top.axhline(value, color="k", lw=1.2, label=label)
        for value, label in (
            (limits[0] + margin, "limit - safety margin"),
            (limits[1] - margin, None),
        ):
            top.axhline(value, color="k", ls="--", lw=0.8, label=label)
        low, high = float(np.min(q[shown])), float(np.max(q[shown]))
        near = min(limits, key=lambda lim: min(abs(lim - low), abs(lim - high)))
        span = max(high - low, abs(near - 0.5 * (low + high)), 0.05)
        top.set_ylim(min(low, near) - 0.15 * span, max(high, near) + 0.15 * span)
        top.set_ylabel("rad")
        bottom.step(t, u_law[shown], where="post", label="the law's command", color="C1")
        bottom.step(t, u_sent[shown], where="post", label="sent (after the filter)", color="C0")
        hits = marked[shown[marked]]
        bottom.plot(times[hits], u_sent[hits], "o", ms=3, color="C3", label="replaced")
        bottom.set_xlabel("time (s)")
        bottom.set_ylabel("torque (N m)")
    axes[0, 0].legend(loc="best", fontsize=8)
    axes[1, 0].legend(loc="best", fontsize=8)
    axes[0, 0].set_title(f"{joint}: {len(marked)} commands replaced")
    axes[0, 1].set_title(f"the second around t = {times[focus]:.2f} s, nearest its limit")
    return _saved(fig, path, dpi=120)


def plot_coverage(
    history: Sequence[Mapping[str, float]], path: str | Path, title: str = ""
) -> Path:
    """The visited Gram matrix against the transitions learned from: its rank (of the
    basis size) and lambda_min on its range, beside the normalised batch loss, one point
    per epoch (rows with ``visited_rank``)."""
    path = Path(path)
    rows = [h for h in history if "visited_rank" in h]
    transitions = np.cumsum([h["transitions"] for h in history])
    done = [t for t, h in zip(transitions, history, strict=True) if "visited_rank" in h]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
    size = rows[0]["visited_rank"] + rows[0]["visited_rank_deficit"] if rows else 0
    top.plot(done, [h["visited_rank"] for h in rows], "o-", label="rank of G")
    top.axhline(size, color="0.4", ls=":", label=f"basis size {size}")
    top.set_ylabel("rank")
    right = top.twinx()
    right.semilogy(done, [h["visited_lambda_min"] for h in rows], "s--", color="C1",
                   label="lambda_min on G's range")  # fmt: skip
    right.set_ylabel("lambda_min", color="C1")
    top.legend(loc="lower right", fontsize=8)
    bottom.semilogy(transitions, [h["normalised_batch_loss"] for h in history], "o-", color="C2")
    bottom.set_ylabel("batch loss (normalised)")
    bottom.set_xlabel("transitions learned from")
    top.set_title(title or "coverage of the basis by the visited (x, v)")
    return _saved(fig, path, dpi=120)


def _saved(fig: plt.Figure, path: Path, dpi: float | None = None) -> Path:
    """Lay ``fig`` out, write it to ``path`` (at ``dpi``; None: matplotlib's) and close it."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_online(
    curves: Mapping[str, Sequence[Mapping[str, float]]], path: str | Path, title: str = ""
) -> Path:
    """Learning while the transitions arrive, one curve per source (``{"robot": rows,
    "in process": rows}``, rows as a robot run's ``online.jsonl``): the rank and
    lambda_min (on its range) of the Gram matrix of the transitions learned from, and the
    held-out RMS residual of each proposal against the law in use's, against the
    transitions learned from."""
    path = Path(path)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6.5, 5.5), sharex=True)
    right = top.twinx()
    size = None
    for index, (label, rows) in enumerate(curves.items()):
        colour = f"C{index}"
        n = [r["transitions"] for r in rows]
        size = size or (rows[0]["visited_rank"] + rows[0]["visited_rank_deficit"] if rows else None)
        top.plot(n, [r["visited_rank"] for r in rows], "o-", ms=3, color=colour,
                 label=f"{label}: rank")  # fmt: skip
        right.semilogy(n, [r["visited_lambda_min"] for r in rows], "--", color=colour,
                       label=f"{label}: lambda_min")  # fmt: skip
        bottom.semilogy(n, [r["current_rms"] for r in rows], "-", color=colour,
                        label=f"{label}: law in use")  # fmt: skip
        taken = [r for r in rows if r["accepted"]]
        bottom.semilogy([r["transitions"] for r in taken], [r["candidate_rms"] for r in taken],
                        "o", ms=4, color=colour, label=f"{label}: proposal taken")  # fmt: skip
        refused = [r for r in rows if not r["accepted"]]
        bottom.semilogy([r["transitions"] for r in refused],
                        [r["candidate_rms"] for r in refused], "x", ms=6, color=colour,
                        label=f"{label}: proposal refused")  # fmt: skip
    if size:
        top.axhline(size, color="0.4", ls=":", label=f"basis size {size}")
    top.set_ylabel("rank of G")
    right.set_ylabel("lambda_min on G's range (dashed)")
    top.legend(loc="lower right", fontsize=7)
    bottom.set_ylabel("held-out RMS residual\n(input units)")
    bottom.set_xlabel("transitions learned from")
    bottom.legend(fontsize=7)
    top.set_title(title or "learning while the transitions arrive")
    return _saved(fig, path, dpi=120)
