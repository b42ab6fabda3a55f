"""Rendering diagrams to SVG, PNG and DOT."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from fbl_drake.bases import AngleFeatures, GaussianRbfBasis, LinearCorrection
from fbl_drake.diagrams import render
from fbl_drake.diagrams.render import RenderDiagram
from fbl_drake.diagrams.training_diagram import BuildTrainingDiagram
from fbl_drake.linearization import ReferenceModel
from fbl_drake.plants import DoublePendulumFactory

needs_dot = pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz dot not installed")

BLOCKS = ("plant", "zoh", "loss", "virtual_input", "linearizing_law/correction")


@pytest.fixture(scope="module")
def training_diagram():
    factory = DoublePendulumFactory()
    rng = np.random.default_rng(0)
    samples = factory.default_state_box().sample(rng, 64)
    features = AngleFeatures(4, (0, 1), samples)
    basis = GaussianRbfBasis.from_samples(features(samples), 8, 1.0, rng)
    return BuildTrainingDiagram(
        factory.make_plant(factory.true_params()),
        factory.make_plant(factory.nominal_params(0.5)),
        factory.xi_selector(),
        ReferenceModel((2, 2), 0.05),
        5,
        LinearCorrection(features, basis, 2),
    ).diagram


@needs_dot
def test_svg_names_the_blocks(training_diagram, tmp_path):
    path = RenderDiagram(training_diagram, tmp_path / "training.svg")
    assert path == tmp_path / "training.svg"
    text = path.read_text()
    assert text.lstrip().startswith("<?xml") and "<svg" in text[:1000]
    assert text.rstrip().endswith("</svg>")
    for name in BLOCKS:
        assert f"name={name}" in text


@needs_dot
def test_png_from_suffix_and_explicit_format(training_diagram, tmp_path):
    png = RenderDiagram(training_diagram, tmp_path / "nested" / "training.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    svg = RenderDiagram(training_diagram, tmp_path / "training.img", format="SVG", max_depth=0)
    text = svg.read_text()
    assert "<svg" in text and "name=training_diagram" in text
    assert "name=plant" not in text  # depth 0 draws the diagram as one block


def test_dot_text_needs_no_graphviz(training_diagram, tmp_path, monkeypatch):
    monkeypatch.setattr(render.shutil, "which", lambda name: None)
    path = RenderDiagram(training_diagram, tmp_path / "training.dot")
    text = path.read_text()
    assert text == training_diagram.GetGraphvizString()
    assert text.lstrip().startswith("digraph")
    for name in BLOCKS:
        assert f"name={name}" in text


@pytest.mark.parametrize("suffix", [".svg", ".png"])
def test_missing_dot_binary_is_reported(training_diagram, tmp_path, monkeypatch, suffix):
    monkeypatch.setattr(render.shutil, "which", lambda name: None)
    path = tmp_path / f"training{suffix}"
    with pytest.raises(RuntimeError, match=r"'dot'.*apt-get install graphviz"):
        RenderDiagram(training_diagram, path)
    assert not path.exists()


def test_unknown_format_is_rejected(training_diagram, tmp_path):
    with pytest.raises(ValueError, match="'pdf'"):
        RenderDiagram(training_diagram, tmp_path / "training.svg", format="pdf")
    with pytest.raises(ValueError, match="'.jpeg'"):
        RenderDiagram(training_diagram, tmp_path / "training.jpeg")
    with pytest.raises(ValueError, match="suffix ''"):
        RenderDiagram(training_diagram, tmp_path / "training")
