"""A neural-network correction: a tanh MLP on the angle features, its output split into
beta_theta (m) and alpha_theta (m x q), with every weight in one flat theta."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeVar

import numpy as np
import torch

from fbl_drake.bases.angle_features import AngleFeatures
from fbl_drake.bases.parameterization import Parameterization

Array = TypeVar("Array", np.ndarray, torch.Tensor)


class FlatMlp:
    """A multilayer perceptron whose weights and biases are one flat float64 vector.

    Layers l = 0..L-1 map ``layer_sizes[l]`` inputs to ``layer_sizes[l + 1]`` outputs;
    every layer but the last is followed by tanh. The flat layout, layer after layer: the
    weight matrix W_l of shape (out_l, in_l), row-major, then the bias b_l (out_l), so layer
    l is ``h_{l+1} = W_l h_l + b_l``. One implementation of the layout (:meth:`layers`)
    serves the numpy forms (:meth:`forward`, :meth:`forward_vector`) and the torch one
    (:meth:`forward_torch`).

    Args:
        layer_sizes: input size, the hidden sizes, output size (at least two entries, each
            >= 1).
    """

    def __init__(self, layer_sizes: Sequence[int]):
        sizes = tuple(int(s) for s in layer_sizes)
        if len(sizes) < 2 or any(s < 1 for s in sizes):
            raise ValueError(
                f"an MLP needs an input and an output size and every size >= 1, got {sizes}"
            )
        self.layer_sizes = sizes
        self._offsets: list[tuple[int, int, int]] = []  # (start, out, in) per layer
        start = 0
        for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True):
            self._offsets.append((start, n_out, n_in))
            start += n_out * n_in + n_out
        self.num_parameters = start

    @property
    def num_layers(self) -> int:
        return len(self._offsets)

    def parameter_slices(self) -> dict[str, slice]:
        """Where each layer's weight and bias sit in theta (``"layer0.weight"``, ...)."""
        slices = {}
        for layer, (start, n_out, n_in) in enumerate(self._offsets):
            end = start + n_out * n_in
            slices[f"layer{layer}.weight"] = slice(start, end)
            slices[f"layer{layer}.bias"] = slice(end, end + n_out)
        return slices

    def layers(self, theta: Array) -> list[tuple[Array, Array]]:
        """(W_l, b_l) views into ``theta`` (a numpy array or a torch tensor)."""
        out = []
        for start, n_out, n_in in self._offsets:
            end = start + n_out * n_in
            out.append((theta[start:end].reshape(n_out, n_in), theta[end : end + n_out]))
        return out

    def forward(self, theta: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The network at inputs z (..., layer_sizes[0]), shape (..., layer_sizes[-1])."""
        layers = self.layers(theta)
        h = z
        for w, b in layers[:-1]:
            h = np.tanh(h @ w.T + b)
        w, b = layers[-1]
        return h @ w.T + b

    def forward_torch(self, theta: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` in torch, differentiable in theta (fused ``addmm`` layers)."""
        layers = self.layers(theta)
        h = z.reshape(-1, z.shape[-1])
        for w, b in layers[:-1]:
            h = torch.tanh(torch.addmm(b, h, w.T))
        w, b = layers[-1]
        return torch.addmm(b, h, w.T).reshape(*z.shape[:-1], w.shape[0])

    def forward_vector(self, theta: np.ndarray, z: np.ndarray) -> np.ndarray:
        """:meth:`forward` of one input vector z (layer_sizes[0],) in numpy, about twice as
        fast as the batched form (the once-per-control-step path)."""
        layers = self.layers(theta)
        h = z
        for w, b in layers[:-1]:
            h = np.tanh(np.dot(w, h) + b)
        w, b = layers[-1]
        return np.dot(w, h) + b

    def initial_parameters(self, rng: np.random.Generator, output_scale: float) -> np.ndarray:
        """Glorot-uniform weights, zero biases; the last layer's weights times
        ``output_scale`` (small but not zero, so gradients reach every layer at once)."""
        theta = np.zeros(self.num_parameters)
        for layer, (start, n_out, n_in) in enumerate(self._offsets):
            bound = np.sqrt(6.0 / (n_in + n_out))
            if layer == self.num_layers - 1:
                bound *= output_scale
            theta[start : start + n_out * n_in] = rng.uniform(-bound, bound, n_out * n_in)
        return theta


#: The forms of :class:`MlpCorrection`.
MLP_STRUCTURES = ("affine", "joint")


class MlpCorrection(Parameterization):
    """Delta u = beta_theta(x) + alpha_theta(x) v from one tanh MLP on z(x) (``affine``,
    the paper's), or Delta u = f_theta(z(x), v) from one tanh MLP on both (``joint``).

    ``affine``: the network maps the standardised features z(x) (sin/cos of the angles,
    the other states) through ``hidden_sizes`` tanh layers to m + m q outputs o (m inputs,
    q virtual inputs; m = q for a square plant): beta_theta = o[:m] and alpha_theta = o[m:]
    read row-major as an m x q matrix (alpha[i, j] = o[m + i q + j]). theta is the
    :class:`FlatMlp` layout of the layers (z -> hidden_1 -> ... -> m + m q). The form of
    the exact correction (affine in v), as the paper writes it.

    ``joint``: the network maps (z(x), v) to m outputs, Delta u itself: the generic policy
    network of an RL library (Stable-Baselines3's MlpPolicy on the observation (x, v)),
    which must learn the affine dependence on v instead of being given it.

    Initial theta: Glorot-uniform hidden layers, zero biases and an output layer drawn the
    same way times ``output_scale``, all from ``rng``: the correction starts near zero
    (near the nominal controller) yet every layer gets a gradient at the first step. (A
    zero output layer would block the gradient of every hidden layer.)

    Args:
        features: the feature map z(x).
        num_inputs: m, the entries of Delta u.
        hidden_sizes: widths of the hidden layers (paper: (64, 64) for the quadrotor,
            (128, 128) for the arm).
        rng: the generator of the initial weights.
        output_scale: the output layer's initial weights relative to Glorot's (> 0).
        input_scale: s, one per input (> 0; default ones): Delta u = s * (beta_theta +
            alpha_theta v) row by row, so that a network output of 1 means the same to
            every input (for an arm: a unit joint acceleration, whatever the joint's
            inertia), and one learning rate suits inputs of very different size.
        structure: ``affine`` (default) or ``joint`` (above).
        num_outputs: q, the entries of v (default: m).
    """

    is_linear = False

    def __init__(
        self,
        features: AngleFeatures,
        num_inputs: int,
        hidden_sizes: Sequence[int],
        rng: np.random.Generator,
        output_scale: float = 0.01,
        input_scale: Sequence[float] | None = None,
        structure: str = "affine",
        num_outputs: int | None = None,
    ):
        if structure not in MLP_STRUCTURES:
            raise ValueError(
                f"MLP structure {structure!r} unknown; expected one of {MLP_STRUCTURES}"
            )
        num_outputs = self.checked_num_outputs(num_inputs, num_outputs)
        hidden = tuple(int(h) for h in hidden_sizes)
        if not hidden or any(h < 1 for h in hidden):
            raise ValueError(
                f"hidden_sizes must be one or more widths >= 1 (e.g. [64, 64]), got {list(hidden_sizes)}"
            )
        if not (np.isfinite(output_scale) and output_scale > 0):
            raise ValueError(f"output_scale must be finite and > 0, got {output_scale}")
        self.features = features
        self.num_states = features.num_states
        self.num_inputs = m = int(num_inputs)
        self.num_outputs = q = int(num_outputs)
        scale = np.ones(m) if input_scale is None else np.asarray(input_scale, float)
        if scale.shape != (m,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            raise ValueError(
                f"input_scale must be {m} finite values > 0 (one per input), got {input_scale!r}"
            )
        self.input_scale = scale
        self._scale_torch = torch.from_numpy(scale.copy())
        self.hidden_sizes = hidden
        self.structure = structure
        if structure == "joint":
            self.network = FlatMlp((features.num_features + q, *hidden, m))
        else:
            self.network = FlatMlp((features.num_features, *hidden, m + m * q))
        self.num_parameters = self.network.num_parameters
        self._initial = self.network.initial_parameters(rng, output_scale)

    def initial_parameters(self) -> np.ndarray:
        return self._initial.copy()

    def _combine(self, o: Array, v: Array) -> Array:
        """beta + alpha v from the network's outputs o (..., m + m q)."""
        m, q = self.num_inputs, self.num_outputs
        alpha = o[..., m:].reshape(*o.shape[:-1], m, q)
        scale = self._scale_torch.to(o.dtype) if isinstance(o, torch.Tensor) else self.input_scale
        return scale * (o[..., :m] + (alpha * v[..., None, :]).sum(-1))

    def correction(self, theta: np.ndarray, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        x, v = np.asarray(x, float), np.asarray(v, float)
        if x.shape[-1] != self.num_states or v.shape[-1] != self.num_outputs:
            raise ValueError(
                f"MlpCorrection expects x (..., {self.num_states}) and v (..., {self.num_outputs}), "
                f"got {x.shape} and {v.shape}"
            )
        theta = np.asarray(theta, float)
        z = self.features(x)
        if self.structure == "joint":
            if x.ndim == 1 and v.ndim == 1:  # one control step: the fast path
                return self.input_scale * self.network.forward_vector(theta, np.concatenate([z, v]))
            lead = np.broadcast_shapes(z.shape[:-1], v.shape[:-1])
            z = np.broadcast_to(z, (*lead, z.shape[-1]))
            inputs = np.concatenate([z, np.broadcast_to(v, (*lead, v.shape[-1]))], axis=-1)
            return self.input_scale * self.network.forward(theta, inputs)
        if x.ndim == 1 and v.ndim == 1:  # one control step: the fast path
            m, o = self.num_inputs, self.network.forward_vector(theta, z)
            return self.input_scale * (o[:m] + np.dot(o[m:].reshape(m, self.num_outputs), v))
        return self._combine(self.network.forward(theta, z), v)

    def correction_torch(
        self, theta: torch.Tensor, x: torch.Tensor, v: torch.Tensor
    ) -> torch.Tensor:
        z = torch.from_numpy(self.features(x.detach().numpy().astype(float))).to(theta.dtype)
        v = v.to(theta.dtype)
        if self.structure == "joint":
            lead = torch.broadcast_shapes(z.shape[:-1], v.shape[:-1])
            z, v = z.expand(*lead, z.shape[-1]), v.expand(*lead, v.shape[-1])
            out = self.network.forward_torch(theta, torch.cat([z, v], -1))
            return self._scale_torch.to(theta.dtype) * out
        out = self.network.forward_torch(theta, z)
        return self._combine(out, v)
