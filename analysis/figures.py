"""Figures of the analysis tools: Gram spectra, the loss along lines and on a 2-D slice."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fbl_drake.analysis.convexity_probe import ConvexityProbe  # noqa: E402
from fbl_drake.analysis.persistency_of_excitation import ExcitationReport  # noqa: E402

#: Relative eigenvalues at or below zero are drawn at this floor.
SPECTRUM_FLOOR = 1e-20
#: Resolution of every PNG written here.
DPI = 120


@contextlib.contextmanager
def _figure(path: str | Path, size: tuple[float, float]) -> Iterator[tuple[plt.Figure, plt.Axes]]:
    """A figure with one axes; on leaving, laid out and written to ``path``, then closed
    (closed without writing when the body raises)."""
    fig, ax = plt.subplots(figsize=size)
    try:
        yield fig, ax
        fig.tight_layout()
        fig.savefig(path, dpi=DPI)
    finally:
        plt.close(fig)


def plot_spectrum(
    reports: Mapping[str, ExcitationReport], path: str | Path, title: str = ""
) -> Path:
    """Eigenvalues over the largest, in descending order, one curve per report, with the
    rank tolerance and the 5-95 % bootstrap band where there is one.

    Parameters
    ----------
    reports : mapping of str to ExcitationReport
        Label -> report (e.g. ``{"G (X x V)": g, "W (true plant)": w}``).
    path : str or Path
        The PNG to write.
    title : str

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        If ``reports`` is empty or a report holds no spectrum.

    Examples
    --------
    >>> plot_spectrum({"G": report}, "spectrum.png")  # doctest: +SKIP
    """
    if not reports:
        raise ValueError("plot_spectrum needs at least one report")
    for label, report in reports.items():
        if report.eigenvalues.size == 0:
            raise ValueError(f"report {label!r} holds no eigenvalues")
    path = Path(path)
    with _figure(path, (7, 4.2)) as (_, ax):
        _draw_spectra(ax, reports, title)
    return path


def _draw_spectra(ax: plt.Axes, reports: Mapping[str, ExcitationReport], title: str) -> None:
    for label, report in reports.items():
        top = report.max_eigenvalue
        relative = np.maximum(report.eigenvalues[::-1] / top, SPECTRUM_FLOOR)
        index = np.arange(1, relative.size + 1)
        (curve,) = ax.semilogy(
            index, relative, lw=1.5, label=f"{label}: rank {report.rank} of {report.dimension}"
        )
        if report.bootstrap is not None:
            low, high = (
                np.maximum(b[::-1] / top, SPECTRUM_FLOOR) for b in report.bootstrap.eigenvalue_bands
            )
            ax.fill_between(index, low, high, color=curve.get_color(), alpha=0.25, lw=0)
        ax.axhline(report.rtol, color=curve.get_color(), ls=":", lw=1)
    ax.plot([], [], "k:", lw=1, label="rank tolerance (rtol)")
    if any(r.bootstrap is not None for r in reports.values()):
        ax.fill_between([], [], [], color="gray", alpha=0.25, label="bootstrap 5-95 %")
    ax.set_xlabel("eigenvalue index (largest first)")
    ax.set_ylabel("eigenvalue / largest")
    ax.set_ylim(bottom=max(SPECTRUM_FLOOR, ax.get_ylim()[0]))
    ax.set_title(title or "Gram spectrum")
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.85)


def plot_lines(probe: ConvexityProbe, path: str | Path, title: str = "") -> Path:
    """The loss along each probed line (points) with its quadratic fit (dashed).

    Parameters
    ----------
    probe : ConvexityProbe
    path : str or Path
        The PNG to write.
    title : str

    Returns
    -------
    Path
    """
    path = Path(path)
    with _figure(path, (6.5, 4.2)) as (_, ax):
        _draw_lines(ax, probe, title)
    return path


def _draw_lines(ax: plt.Axes, probe: ConvexityProbe, title: str) -> None:
    fine = np.linspace(-1.0, 1.0, 201)
    for k, line in enumerate(probe.lines):
        c0, c1, c2 = line.coefficients
        (points,) = ax.plot(
            line.steps,
            line.losses,
            "o",
            ms=4,
            label=f"line {k} (fit residual {line.relative_residual:.2g})",
        )
        ax.plot(fine, c0 + c1 * fine + c2 * fine**2, "--", color=points.get_color(), lw=1)
    ax.set_xlabel(
        f"t  (theta = theta0 + t d; at t = +-1 the correction moves by RMS {probe.radius:g})"
    )
    ax.set_ylabel(f"{probe.loss_name} loss")
    ax.set_title(title or f"{probe.loss_name} loss along random lines (dashed: quadratic fits)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best", framealpha=0.85)


def plot_slice(probe: ConvexityProbe, path: str | Path, title: str = "") -> Path:
    """The loss on the probe's 2-D slice (filled contours) and its quadratic fit (lines).

    Parameters
    ----------
    probe : ConvexityProbe
        Probed with a slice.
    path : str or Path
        The PNG to write.
    title : str

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        If the probe has no slice.
    """
    if probe.slice is None:
        raise ValueError("the probe has no 2-D slice (probe_convexity with slice_points=0)")
    path = Path(path)
    with _figure(path, (6, 5)) as (fig, ax):
        _draw_slice(fig, ax, probe, title)
    return path


def _draw_slice(fig: plt.Figure, ax: plt.Axes, probe: ConvexityProbe, title: str) -> None:
    s = probe.slice
    A, B = np.meshgrid(s.a, s.b, indexing="ij")
    c = s.coefficients
    # The fit on the probed grid, as the losses: where the loss is quadratic, they coincide.
    fit = c[0] + c[1] * A + c[2] * B + c[3] * A * A + c[4] * A * B + c[5] * B * B
    filled = ax.contourf(A, B, s.losses, levels=20, cmap="viridis")
    ax.contour(A, B, fit, levels=filled.levels, colors="white", linewidths=0.7, linestyles="--")
    fig.colorbar(filled, ax=ax, label=f"{probe.loss_name} loss")
    ax.plot(0, 0, "r+", ms=12, mew=2, label="theta0")
    ax.set_xlabel("a (along d1)")
    ax.set_ylabel("b (along d2)")
    ax.set_aspect("equal")
    ax.set_title(
        title
        or f"{probe.loss_name} loss on a 2-D slice\n(dashed: quadratic fit, residual "
        f"{s.relative_residual:.2g})",
        fontsize=9,
    )
    ax.legend(loc="upper right", fontsize=8)
