"""Meshcat animations of tracking runs: the plant beside its desired trajectory, as HTML.

A tracking run (:class:`~fbl_drake.diagrams.tracking_diagram.TrackingResult`, with the
plant states it logged) is replayed into Drake's :class:`~pydrake.geometry.Meshcat` as a
recording and saved with ``Meshcat.StaticHtml()``: one self-contained file that plays in
a browser without a server or network. Meshcat itself serves on loopback only.

Each plant family draws itself with one function, a *drawing*, registered under the
family's name (``PlantFactory.name``)::

    @register_drawing("my-family")
    def draw_my_family(meshcat, factory, result):
        meshcat.SetObject("plant/body", Box(0.2, 0.1, 0.1), Rgba(0.2, 0.4, 0.8, 1))
        meshcat.SetLine("desired/path", path_points, 2.0, DESIRED_COLOR)  # static

        def pose(x, y_desired):
            return {"plant/body": RigidTransform(x[:3])}

        return pose

The drawing adds the geometry (simple shapes: ``Box``, ``Cylinder``, ``Sphere``) and any
static lines, and returns ``pose(x, y_desired)``, which maps one logged sample, the plant
state and the desired outputs, to the transforms of the moving Meshcat paths. Recording,
frame timing and the file are handled here (:func:`record_tracking_animation`,
:func:`write_tracking_animation`). The double pendulum, the quadrotor, the arm and the
cart-pole are drawn below; another family is added by writing and registering its drawing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydrake.geometry import Box, Cylinder, Meshcat, MeshcatParams, Rgba, Sphere
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from fbl_drake import checks
from fbl_drake.diagrams.tracking_diagram import TrackingResult
from fbl_drake.plants.plant_factory import PlantFactory

#: The transforms of the moving Meshcat paths at one logged sample, from its state and desired
#: outputs, as returned by a drawing.
Pose = Callable[[np.ndarray, np.ndarray], dict[str, RigidTransform]]
#: A family's drawing, which adds its geometry and static lines and returns its pose function.
Drawing = Callable[[Meshcat, PlantFactory, TrackingResult], Pose]

#: The drawing of each plant family, by ``PlantFactory.name`` (see ``register_drawing``).
DRAWINGS: dict[str, Drawing] = {}

PLANT_COLOR = Rgba(0.25, 0.45, 0.85, 1.0)
JOINT_COLOR = Rgba(0.15, 0.15, 0.15, 1.0)
DESIRED_COLOR = Rgba(0.1, 0.75, 0.25, 0.45)
#: The animation plays at most this many frames per second (logged samples are thinned).
MAX_FRAMES_PER_SECOND = 50.0


def register_drawing(family: str) -> Callable[[Drawing], Drawing]:
    """Register a drawing for the plant family named ``family`` (a decorator).

    Args:
        family: the family's ``PlantFactory.name`` (``double-pendulum``, ``quadrotor``).

    Returns:
        A decorator that records its function in :data:`DRAWINGS` and returns it unchanged.
    """

    def decorate(drawing: Drawing) -> Drawing:
        DRAWINGS[family] = drawing
        return drawing

    return decorate


def drawing_for(factory: PlantFactory) -> Drawing:
    """The registered drawing of ``factory``'s family.

    Raises:
        ConfigError: if no drawing is registered for ``factory.name``.
    """
    if factory.name not in DRAWINGS:
        raise checks.ConfigError(
            f"no Meshcat drawing for plant family {factory.name!r}; register one with "
            f"fbl_drake.experiments.animation.register_drawing (drawn: {sorted(DRAWINGS)})"
        )
    return DRAWINGS[factory.name]


def start_meshcat() -> Meshcat:
    """A Meshcat server on loopback (``localhost``, the first free port from 7000)."""
    params = MeshcatParams()
    params.host = "localhost"
    return Meshcat(params)


def record_tracking_animation(
    meshcat: Meshcat,
    factory: PlantFactory,
    result: TrackingResult,
    max_frames_per_second: float = MAX_FRAMES_PER_SECOND,
) -> int:
    """Draw ``result`` into ``meshcat`` as a recorded animation; return the frame count.

    The scene is cleared, the family's drawing adds its geometry, and every logged sample
    (thinned to at most ``max_frames_per_second``) becomes one frame of the recording,
    which is then published (``PublishRecording``) so that ``StaticHtml()`` holds it.

    Args:
        meshcat: the Meshcat to draw into.
        factory: the plant family of the run (selects the drawing).
        result: a tracking run with its states (``result.x``).
        max_frames_per_second: upper bound on the playback rate.

    Raises:
        ConfigError: if the run holds no states or no samples, or the family has no drawing.
    """
    if result.x is None or len(result.times) == 0:
        raise checks.ConfigError("the tracking result holds no logged states to animate")
    drawing = drawing_for(factory)
    times = np.asarray(result.times, float)
    dt = float(np.median(np.diff(times))) if times.size > 1 else 1.0 / max_frames_per_second
    stride = max(1, math.ceil(1.0 / (dt * max_frames_per_second)))
    frames_per_second = 1.0 / (dt * stride)
    meshcat.Delete()
    meshcat.DeleteRecording()
    pose = drawing(meshcat, factory, result)
    meshcat.StartRecording(frames_per_second, set_visualizations_while_recording=True)
    samples = range(0, times.size, stride)
    for frame, k in enumerate(samples):
        # A quarter frame in, so that rounding time * fps never merges two frames.
        time_in_recording = (frame + 0.25) / frames_per_second
        for path, transform in pose(result.x[k], result.y_desired[k]).items():
            meshcat.SetTransform(path, transform, time_in_recording=time_in_recording)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    return len(samples)


def write_tracking_animation(
    factory: PlantFactory,
    result: TrackingResult,
    path: str | Path,
    meshcat: Meshcat | None = None,
) -> Path:
    """Write the animation of a tracking run as one self-contained HTML file.

    Args:
        factory: the plant family of the run.
        result: a tracking run with its states (``result.x``).
        path: the HTML file to write; missing parent folders are created.
        meshcat: the Meshcat to draw into (default: a new one on loopback).

    Returns:
        The written file.
    """
    meshcat = meshcat or start_meshcat()
    record_tracking_animation(meshcat, factory, result)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(meshcat.StaticHtml(), encoding="utf-8")
    return path


def _rod(meshcat: Meshcat, path: str, length: float, radius: float, color: Rgba) -> None:
    """A cylinder from the origin of ``path``'s parent along -z, of ``length``."""
    meshcat.SetObject(path, Cylinder(radius, length), color)
    meshcat.SetTransform(path, RigidTransform([0.0, 0.0, -length / 2]))


def _pendulum_links(meshcat: Meshcat, prefix: str, l1: float, l2: float, color: Rgba) -> None:
    """Two links under ``prefix``/link1 and ``prefix``/link1/link2 (joint frames)."""
    link1, link2 = f"{prefix}/link1", f"{prefix}/link1/link2"
    for link, length in ((link1, l1), (link2, l2)):
        _rod(meshcat, f"{link}/rod", length, 0.03, color)
        meshcat.SetObject(f"{link}/mass", Sphere(0.09), color)
        meshcat.SetTransform(f"{link}/mass", RigidTransform([0.0, 0.0, -length]))


@register_drawing("double-pendulum")
def draw_double_pendulum(meshcat: Meshcat, factory: PlantFactory, result: TrackingResult) -> Pose:
    """The double pendulum swinging in the x-z plane (q = 0 hangs down) from a pivot above
    the ground grid, a translucent green copy at the desired angles, and the desired path
    of the second mass."""
    params = factory.true_params()
    l1, l2 = float(params.l1), float(params.l2)
    pivot = np.array([0.0, 0.0, l1 + l2 + 0.2])  # hanging above Meshcat's ground grid
    for root in ("plant", "desired"):
        meshcat.SetTransform(root, RigidTransform(pivot))
    reach = l1 + l2
    # Looking along +y at the x-z plane the pendulum swings in.
    meshcat.SetCameraPose(pivot + [0.0, -2.5 * reach, 0.0], pivot - [0.0, 0.0, 0.4 * reach])
    meshcat.SetObject("plant/pivot", Sphere(0.05), JOINT_COLOR)
    _pendulum_links(meshcat, "plant", l1, l2, PLANT_COLOR)
    _pendulum_links(meshcat, "desired", l1, l2, DESIRED_COLOR)

    def tip(q: np.ndarray) -> np.ndarray:
        # R_y(q) (0, 0, -l) = (-l sin q, 0, -l cos q).
        elbow = np.array([-l1 * np.sin(q[0]), 0.0, -l1 * np.cos(q[0])])
        return elbow + [-l2 * np.sin(q[0] + q[1]), 0.0, -l2 * np.cos(q[0] + q[1])]

    path = np.array([tip(q) for q in result.y_desired]).T  # in the frame of "desired"
    meshcat.SetLine("desired/tip_path", path, 2.0, DESIRED_COLOR)

    def joints(prefix: str, q: np.ndarray) -> dict[str, RigidTransform]:
        return {
            f"{prefix}/link1": RigidTransform(RotationMatrix.MakeYRotation(q[0])),
            f"{prefix}/link1/link2": RigidTransform(
                RotationMatrix.MakeYRotation(q[1]), [0.0, 0.0, -l1]
            ),
        }

    def pose(x: np.ndarray, y_desired: np.ndarray) -> dict[str, RigidTransform]:
        return {**joints("plant", x[:2]), **joints("desired", y_desired[:2])}

    return pose


@register_drawing("quadrotor")
def draw_quadrotor(meshcat: Meshcat, factory: PlantFactory, result: TrackingResult) -> Pose:
    """The quadrotor as a body and four rotors (attitude R = Rz(yaw) Ry(pitch) Rx(roll)), a
    green marker on the desired position and the desired path as a line."""
    arm = 0.35
    meshcat.SetObject("plant/body/hub", Box(0.25, 0.25, 0.08), PLANT_COLOR)
    meshcat.SetObject("plant/body/arm_x", Box(2 * arm, 0.04, 0.03), JOINT_COLOR)
    meshcat.SetObject("plant/body/arm_y", Box(0.04, 2 * arm, 0.03), JOINT_COLOR)
    for i, (dx, dy) in enumerate(((arm, 0), (-arm, 0), (0, arm), (0, -arm))):
        rotor = f"plant/body/rotor{i}"
        meshcat.SetObject(rotor, Cylinder(0.14, 0.02), Rgba(0.85, 0.3, 0.2, 0.8))
        meshcat.SetTransform(rotor, RigidTransform([dx, dy, 0.04]))
    meshcat.SetObject("desired/marker", Sphere(0.08), DESIRED_COLOR)
    positions = np.asarray(result.y_desired)[:, :3]
    meshcat.SetLine("desired/path", positions.T.copy(), 2.0, DESIRED_COLOR)
    centre = positions.mean(axis=0)
    span = float(np.ptp(positions, axis=0).max()) if positions.size else 1.0
    meshcat.SetCameraPose(centre + [1.2 * span, -1.2 * span, 0.8 * span], centre)

    def pose(x: np.ndarray, y_desired: np.ndarray) -> dict[str, RigidTransform]:
        pitch, roll, yaw = x[3], x[4], x[5]
        return {
            "plant/body": RigidTransform(RollPitchYaw(roll, pitch, yaw), x[:3]),
            "desired/marker": RigidTransform(y_desired[:3]),
        }

    return pose


def _arm_links(meshcat: Meshcat, roots: dict[str, Rgba]) -> Callable[[str, np.ndarray], dict]:
    """Baxter's right arm as rods between its joints and spheres at them (the kinematics of
    the shipped description), once under each root of ``roots`` in its colour; returns
    ``body_poses(root, q)``, the transforms of that root's bodies at joint angles q."""
    from fbl_drake.plants.arm_plant import JOINTS, MakeArmModel

    model = MakeArmModel()
    context = model.CreateDefaultContext()
    # Each body that carries a joint to its child: the fixed offset of that joint's frame.
    offsets = {}
    for name in (*JOINTS, "right_hand"):
        frame = model.GetJointByName(name).frame_on_parent()
        offsets[frame.body().name()] = frame.GetFixedPoseInBodyFrame().translation()
    bodies = [model.GetBodyByName(name) for name in offsets]
    hand = model.GetBodyByName("right_hand")
    for root, color in roots.items():
        for body in bodies:
            offset = offsets[body.name()]
            length = float(np.linalg.norm(offset))
            path = f"{root}/{body.name()}"
            meshcat.SetObject(
                f"{path}/joint", Sphere(0.035), JOINT_COLOR if root == "plant" else color
            )
            if length > 1e-9:
                meshcat.SetObject(f"{path}/rod", Cylinder(0.025, length), color)
                axis = RotationMatrix.MakeFromOneVector(offset / length, 2)
                meshcat.SetTransform(f"{path}/rod", RigidTransform(axis, offset / 2))
        meshcat.SetObject(f"{root}/right_hand/joint", Sphere(0.04), color)

    def body_poses(root: str, q: np.ndarray) -> dict[str, RigidTransform]:
        model.SetPositions(context, q)
        return {
            f"{root}/{body.name()}": model.EvalBodyPoseInWorld(context, body)
            for body in (*bodies, hand)
        }

    return body_poses


@register_drawing("arm")
def draw_arm(meshcat: Meshcat, factory: PlantFactory, result: TrackingResult) -> Pose:
    """Baxter's right arm as rods between its joints and spheres at them (the kinematics of
    the shipped description), a translucent green copy at the desired joint angles, and the
    desired path of the hand."""
    body_poses = _arm_links(meshcat, {"plant": PLANT_COLOR, "desired": DESIRED_COLOR})
    hand_path = np.array(
        [body_poses("desired", q)["desired/right_hand"].translation() for q in result.y_desired]
    )
    meshcat.SetLine("desired/hand_path", hand_path.T.copy(), 2.0, DESIRED_COLOR)
    centre = hand_path.mean(axis=0) if len(hand_path) else np.zeros(3)
    meshcat.SetCameraPose(centre + [1.6, -1.2, 0.9], centre)

    def pose(x: np.ndarray, y_desired: np.ndarray) -> dict[str, RigidTransform]:
        return {**body_poses("plant", x[:7]), **body_poses("desired", y_desired[:7])}

    return pose


@register_drawing("arm-hand")
def draw_arm_hand(meshcat: Meshcat, factory: PlantFactory, result: TrackingResult) -> Pose:
    """The arm as :func:`draw_arm` draws it, with y = the hand's position: the desired
    path of the hand (the circle) as a green line, a green marker on the desired position,
    and the hand's own path as a line."""
    body_poses = _arm_links(meshcat, {"plant": PLANT_COLOR})
    desired = np.asarray(result.y_desired, float)[:, :3]
    meshcat.SetLine("desired/hand_path", desired.T.copy(), 2.0, DESIRED_COLOR)
    meshcat.SetLine("plant_hand_path", np.asarray(result.y)[:, :3].T.copy(), 1.5, PLANT_COLOR)
    meshcat.SetObject("desired/marker", Sphere(0.03), DESIRED_COLOR)
    centre = desired.mean(axis=0) if len(desired) else np.zeros(3)
    meshcat.SetCameraPose(centre + [1.6, -1.2, 0.9], centre)

    def pose(x: np.ndarray, y_desired: np.ndarray) -> dict[str, RigidTransform]:
        return {**body_poses("plant", x[:7]), "desired/marker": RigidTransform(y_desired[:3])}

    return pose


@register_drawing("cart-pole")
def draw_cart_pole(meshcat: Meshcat, factory: PlantFactory, result: TrackingResult) -> Pose:
    """The cart as a box on a rail along x, its pole swinging in the x-z plane (angle 0
    hangs down), and a translucent green cart at the desired position."""
    length = float(factory.true_params().pole_length)
    height = length + 0.3  # the rail, above Meshcat's ground grid
    span = max(1.0, float(np.max(np.abs(result.y_desired[:, 0]), initial=0.0)) + 0.5)
    meshcat.SetObject("rail", Box(2 * span + 0.6, 0.02, 0.02), JOINT_COLOR)
    meshcat.SetTransform("rail", RigidTransform([0.0, 0.0, height]))
    meshcat.SetObject("plant/cart", Box(0.3, 0.15, 0.12), PLANT_COLOR)
    _rod(meshcat, "plant/cart/pole/rod", length, 0.015, PLANT_COLOR)
    meshcat.SetObject("plant/cart/pole/mass", Sphere(0.06), PLANT_COLOR)
    meshcat.SetTransform("plant/cart/pole/mass", RigidTransform([0.0, 0.0, -length]))
    meshcat.SetObject("desired/cart", Box(0.3, 0.15, 0.12), DESIRED_COLOR)
    meshcat.SetCameraPose([0.0, -3.0 * span, height], [0.0, 0.0, height - 0.3 * length])

    def pose(x: np.ndarray, y_desired: np.ndarray) -> dict[str, RigidTransform]:
        return {
            "plant/cart": RigidTransform([x[0], 0.0, height]),
            "plant/cart/pole": RigidTransform(RotationMatrix.MakeYRotation(x[1])),
            "desired/cart": RigidTransform([y_desired[0], 0.0, height]),
        }

    return pose
