"""Render any Drake diagram to SVG, PNG (Graphviz through pydot) or DOT text."""

from __future__ import annotations

import shutil
from pathlib import Path

import pydot
from pydrake.systems.framework import Diagram

#: Formats by file suffix; "dot" writes the Graphviz source and needs no Graphviz.
FORMATS = {".svg": "svg", ".png": "png", ".dot": "dot", ".gv": "dot"}


def RenderDiagram(
    diagram: Diagram,
    path: str | Path,
    format: str | None = None,
    max_depth: int | None = None,
) -> Path:
    """Write ``diagram``'s graph (``GetGraphvizString``) to ``path``.

    Parameters
    ----------
    diagram
        Any Drake system; diagrams show their subsystems and connections.
    path
        The file to write; missing parent folders are created.
    format
        ``"svg"``, ``"png"`` or ``"dot"``; by default taken from the suffix of ``path``
        (``.svg``, ``.png``, ``.dot`` or ``.gv``).
    max_depth
        Depth of nested diagrams to draw (0 draws the diagram as one block); ``None``
        draws every level.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    ValueError
        If the format (given or from the suffix) is not one of svg, png, dot.
    RuntimeError
        If SVG or PNG is asked for and the Graphviz ``dot`` binary is not on the PATH.
    """
    path = Path(path)
    if format is None:
        if path.suffix.lower() not in FORMATS:
            raise ValueError(
                f"cannot tell the format from the suffix {path.suffix!r} of {str(path)!r}; "
                f"use one of {sorted(FORMATS)} or pass format='svg', 'png' or 'dot'"
            )
        format = FORMATS[path.suffix.lower()]
    fmt = format.lower()
    if fmt not in set(FORMATS.values()):
        raise ValueError(f"unknown format {format!r}; use 'svg', 'png' or 'dot'")
    text = diagram.GetGraphvizString(max_depth=max_depth)
    if fmt == "dot":
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        return path
    dot = shutil.which("dot")
    if dot is None:
        raise RuntimeError(
            f"rendering {fmt.upper()} needs the Graphviz 'dot' binary, which is not on the PATH; "
            "install Graphviz (e.g. `apt-get install graphviz`) or write a .dot file instead"
        )
    graphs = pydot.graph_from_dot_data(text)
    if not graphs:
        raise RuntimeError(f"pydot could not parse the Graphviz text of {diagram.get_name()!r}")
    data = graphs[0].create(prog=dot, format=fmt)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path
