"""Meshcat animations of tracking runs: the recorded frames in the HTML, the CLI option."""

import numpy as np
import pytest
from meshcat_html import keyframes

from fbl_drake.cli import main
from fbl_drake.diagrams.tracking_diagram import TrackingResult
from fbl_drake.experiments import animation
from fbl_drake.plants import DoublePendulumFactory, QuadrotorFactory


def fake_run(times: np.ndarray, x: np.ndarray, y_desired: np.ndarray) -> TrackingResult:
    return TrackingResult(times, y_desired, y_desired, 0.0, False, x=x)


def test_double_pendulum_frames_follow_the_states(tmp_path):
    times = np.arange(11) * 0.05
    q = np.stack([0.1 * np.arange(11), -0.05 * np.arange(11)], axis=1)
    x = np.hstack([q, np.zeros_like(q)])
    path = animation.write_tracking_animation(
        DoublePendulumFactory(), fake_run(times, x, q), tmp_path / "sub" / "dp.html"
    )
    html = path.read_text(encoding="utf-8")
    assert html.lstrip().startswith("<!DOCTYPE html>") or "<html" in html[:500]
    tracks = keyframes(html)
    # One frame per logged sample (20 per second at dt = 0.05), plant and desired copy.
    for name in ("/drake/plant/link1", "/drake/plant/link1/link2", "/drake/desired/link1"):
        assert len(tracks[name]) == 11, name
    # The second link's joint sits at the end of the first (l1 = 1, along -z).
    assert tracks["/drake/plant/link1/link2"][0][1] == pytest.approx([0.0, 0.0, -1.0])
    frames = [t for t, _ in tracks["/drake/plant/link1"]]
    assert frames == sorted(frames) and len(set(frames)) == 11


def test_quadrotor_frames_hold_its_positions_thinned_to_the_frame_rate(tmp_path):
    times = np.arange(201) * 0.01  # 100 samples per second: every second one is drawn
    x = np.zeros((201, 14))
    x[:, 0] = np.linspace(0.0, 2.0, 201)
    x[:, 2] = 5.0
    y_desired = np.zeros((201, 4))
    y_desired[:, 1] = 1.0
    html = animation.write_tracking_animation(
        QuadrotorFactory(), fake_run(times, x, y_desired), tmp_path / "quad.html"
    ).read_text(encoding="utf-8")
    tracks = keyframes(html)
    body, marker = tracks["/drake/plant/body"], tracks["/drake/desired/marker"]
    assert len(body) == len(marker) == 101
    assert body[-1][1] == pytest.approx([2.0, 0.0, 5.0])
    assert marker[0][1] == pytest.approx([0.0, 1.0, 0.0])


def test_a_family_without_a_drawing_is_named_in_the_error():
    class Unknown(DoublePendulumFactory):
        name = "no-such-family"

    times = np.zeros(1)
    with pytest.raises(ValueError, match="no-such-family"):
        animation.record_tracking_animation(
            animation.start_meshcat(),
            Unknown(),
            fake_run(times, np.zeros((1, 4)), np.zeros((1, 2))),
        )


def test_a_registered_drawing_is_used_for_its_family(tmp_path):
    from pydrake.geometry import Sphere
    from pydrake.math import RigidTransform

    class Ball(DoublePendulumFactory):
        name = "test-ball"

    @animation.register_drawing("test-ball")
    def draw_ball(meshcat, factory, result):
        meshcat.SetObject("plant/ball", Sphere(0.1))
        return lambda x, y_desired: {"plant/ball": RigidTransform([x[0], 0.0, 0.0])}

    try:
        times = np.arange(3) * 0.05
        x = np.zeros((3, 4))
        x[:, 0] = [0.0, 1.0, 2.0]
        html = animation.write_tracking_animation(
            Ball(), fake_run(times, x, np.zeros((3, 2))), tmp_path / "ball.html"
        ).read_text(encoding="utf-8")
    finally:
        del animation.DRAWINGS["test-ball"]
    assert [p[0] for _, p in keyframes(html)["/drake/plant/ball"]] == [0.0, 1.0, 2.0]


def test_track_writes_the_meshcat_animation_of_a_run(tmp_path):
    run = tmp_path / "run"
    small = [
        "-o", "learner.rounds=1", "-o", "learner.rollouts_per_round=20",
        "-o", "evaluation.num_samples=20", "-o", "basis.degree=1",
    ]  # fmt: skip
    assert main(["train", "double-pendulum", "--output", str(run), "--no-progress",
                 "--no-render", *small]) == 0  # fmt: skip
    html_path = tmp_path / "anim" / "track.html"
    code = main(["track", str(run), "--duration", "1.0", "--meshcat-html", str(html_path)])
    assert code == 0
    tracks = keyframes(html_path.read_text(encoding="utf-8"))
    assert len(tracks["/drake/plant/link1"]) == 21  # 1 s at dt = 0.05, both ends
    assert len(tracks["/drake/desired/link1"]) == 21


def test_arm_frames_put_the_hand_where_the_kinematics_do(tmp_path):
    from fbl_drake.plants import ArmFactory, MakeArmModel

    times = np.arange(6) * 0.05
    q = np.tile(np.asarray(ArmFactory.reference_centre), (6, 1))
    q[:, 1] += np.linspace(0.0, 0.5, 6)  # s1 moves
    x = np.hstack([q, np.zeros_like(q)])
    html = animation.write_tracking_animation(
        ArmFactory(), fake_run(times, x, q), tmp_path / "arm.html"
    ).read_text(encoding="utf-8")
    tracks = keyframes(html)
    hand = tracks["/drake/plant/right_hand"]
    assert len(hand) == len(tracks["/drake/desired/right_upper_shoulder"]) == 6
    model = MakeArmModel()
    context = model.CreateDefaultContext()
    model.SetPositions(context, q[-1])
    expected = model.EvalBodyPoseInWorld(context, model.GetBodyByName("right_hand"))
    assert hand[-1][1] == pytest.approx(expected.translation(), abs=1e-9)
