"""Every command in the README and every script runs (in a smoke mode where it trains)."""

import json
import re
import sys
from pathlib import Path

import pytest
from script_helpers import bench_figures, printed_figures, run_script

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
#: The usage guide the README links: the command line, the systems and the tools.
USAGE = (ROOT / "docs" / "usage.md").read_text(encoding="utf-8")


def _run_example(text: str, naming: str, tmp_path) -> str:
    """Run the first ```python block of ``text`` that contains ``naming`` as a script in
    ``tmp_path``; its standard output."""
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    example = next((b for b in blocks if naming in b), None)
    assert example is not None, f"no Python example naming {naming!r}"
    script = tmp_path / "example.py"
    script.write_text(example, encoding="utf-8")
    return run_script([sys.executable, str(script)], cwd=tmp_path)


def test_readme_python_example_runs(tmp_path):
    out = _run_example(README, "", tmp_path)
    assert (tmp_path / "training_diagram.svg").read_text().lstrip().startswith(("<?xml", "<svg"))
    numbers = [float(t) for t in re.findall(r"[-+]?\d+\.\d+(?:e[-+]?\d+)?|nan", out)]
    assert len(numbers) >= 5  # the first sample is NaN, then five losses


def test_usage_derived_linearization_example_runs(tmp_path):
    out = _run_example(USAGE, "derive_linearization", tmp_path)
    assert "(4, 4, 4, 2)" in out


def test_readme_names_the_two_commands_and_ci_runs_the_test_command():
    assert "bash scripts/setup.sh && python3 -m fbl_drake train double-pendulum" in README
    assert "python3 -m pytest" in README
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert "bash scripts/setup.sh" in ci and "python3 -m pytest" in ci


def test_shell_scripts_parse():
    for script in (ROOT / "scripts" / "setup.sh", ROOT / ".ci" / "run"):
        run_script(["bash", "-n", str(script)], cwd=ROOT)


#: Each bench script's smoke run costs a fresh interpreter, the problem's build and its
#: learners (scale.py: worker processes too): they run in the slow job (``pytest -m slow``,
#: which ``.ci/run`` runs after the default suite); the library they drive is tested here.
SLOW = pytest.mark.slow


#: Figures each bench script's smoke run prints (among others).
BENCH_FIGURES = {
    "double_pendulum.py": {
        "reinforce_wall_s",
        "reinforce_normalised_loss",
        "least_squares_normalised_loss",
        "least_squares_transitions",
        "tracking_rms_ideal",
        "tracking_rms_nominal",
        "tracking_rms_reinforce",
        "tracking_rms_least_squares",
    },
    "rbf_width.py": set(),
    "scale.py": {
        "dp_reinforce_serial_epoch_s",
        "dp_reinforce_process_2_transitions_per_s",
        "dp_reinforce_projected_epoch_s_128",
        "speedup_process_2",
        "speedup_ray_2",
    },
    "stand_in.py": set(),
    "robot.py": {
        "latency_p99_ms",
        "missed_commands",
        "refused_messages",
        "tracking_l2_robot",
        "tracking_l2_nominal",
        "sim_tracking_l2_learned",
        "robot_over_sim",
    },
    "task_space_variants.py": {
        "kp10_3x5000_learned_rms",
        "kp40_3x5000_nominal_rms",
        "kp10_2x3000_learned_lost_s",
        "hold_none_kp40_w2_excursion",
    },
}


@SLOW
@pytest.mark.parametrize("script", list(BENCH_FIGURES))
def test_bench_scripts_run_in_smoke_mode(script, tmp_path):
    args = ["--smoke"]
    if script == "robot.py":  # its run folders, not the checkout's bench_output/
        args += ["--output", str(tmp_path / "out")]
    figures = bench_figures(script, *args, cwd=tmp_path)
    assert BENCH_FIGURES[script] <= set(figures), BENCH_FIGURES[script] - set(figures)
    if script == "task_space_variants.py":
        for run in ("metric_euclidean_0.1ms", "posture_none_1ms", "hold_posture_kp10"):
            assert float(figures[f"{run}_rms"]) > 0, run


@SLOW  # SB3 and the project trained side by side (the Gym adapter: tests/test_gym_env.py)
@pytest.mark.parametrize(("system", "inputs"), [("double-pendulum", 2), ("quadrotor", 4)])
def test_sb3_comparison_runs_in_smoke_mode(system, inputs, tmp_path):
    pytest.importorskip("stable_baselines3", reason="the gym extra is not installed")
    script = str(ROOT / "bench" / "sb3_comparison.py")
    out = run_script([sys.executable, script, "--quick", "--system", system], cwd=tmp_path)
    figures = dict(line.split(": ", 1) for line in out.splitlines() if ": " in line)
    for name in (
        "own_transitions_per_s",
        "sb3_transitions_per_s",
        "own_normalised_loss",
        "sb3_normalised_loss",
    ):
        assert float(figures[name]) > 0, name
    assert figures["compare_system"] == system
    # SB3 collects whole rollouts of n_steps: at least the project's transitions.
    assert int(figures["sb3_steps"]) >= int(figures["compare_transitions"])
    assert len(figures["sb3_action_scale"].split()) == inputs
    if system == "quadrotor":  # the same policy form and start as SB3's (its docstring)
        assert figures["own_basis"] == "mlp_joint"
        assert figures["sb3_action_scale_kind"] == "input"
        assert figures["sb3_action_scale"] == "1 1 1 1"  # sigma 1 x the input scale of ones


@SLOW  # two comparisons; the process workers' batches equal the serial ones in
# tests/test_process_worker.py
def test_sb3_comparison_on_two_cores_keeps_the_projects_numbers(tmp_path):
    # --workers 2: the project's learner collects on two processes, whose batches are the
    # serial ones exactly, so its l-bar is the serial run's; SB3 steps two environments.
    pytest.importorskip("stable_baselines3", reason="the gym extra is not installed")
    script = str(ROOT / "bench" / "sb3_comparison.py")
    runs = {}
    for workers in ("1", "2"):
        out = run_script([sys.executable, script, "--quick", "--workers", workers], cwd=tmp_path)
        runs[workers] = dict(line.split(": ", 1) for line in out.splitlines() if ": " in line)
    assert runs["2"]["compare_workers"] == "2" and runs["1"]["compare_workers"] == "1"
    assert runs["2"]["own_normalised_loss"] == runs["1"]["own_normalised_loss"]
    assert int(runs["2"]["sb3_steps"]) >= int(runs["2"]["compare_transitions"])
    assert float(runs["2"]["sb3_normalised_loss"]) > 0


@pytest.mark.slow
def test_readme_main_job_runs_as_written(tmp_path):
    """The README's main job with its default settings (about a minute)."""
    out = run_script(
        [sys.executable, "-m", "fbl_drake", "train", "double-pendulum", "--no-progress"],
        cwd=tmp_path,
        timeout=1800,
    )
    figures = dict(line.split(": ", 1) for line in out.splitlines() if ": " in line)
    assert float(figures["normalised_loss"]) < 1e-2


@SLOW  # two learners, two references x five controllers, a second process
def test_quadrotor_bench_runs_in_quick_mode(tmp_path):
    script = ROOT / "bench" / "quadrotor.py"
    args = ["--quick", "--scales", "0.6", "--output", "figs"]
    names = set(bench_figures("quadrotor.py", *args, cwd=tmp_path))
    expected = {"linearization_us_per_step"} | {
        f"scale_0.6.{name}"
        for name in ("ppo_wall_s", "ppo_normalised_loss", "ls_normalised_loss", "ls_transitions")
    }
    for reference in ("figure_eight", "corkscrew"):
        controllers = ("ideal", "nominal", "ls", "ppo", "linear")
        expected |= {f"scale_0.6.{reference}.rms_{c}" for c in controllers}
    assert expected <= names, expected - names
    for name in ("fig3a_figure_eight.png", "fig3a_corkscrew.png", "fig3b_learning_curves.png"):
        assert (tmp_path / "figs" / name).read_bytes().startswith(b"\x89PNG"), name
    # The saved curve draws Fig. 3b again, alone or beside other runs' curves.
    curve = json.loads((tmp_path / "figs" / "curve_scale_0.6.json").read_text())
    assert curve["epochs"] == [0, 1, 2] and len(curve["losses"]) == 3
    run_script(
        [sys.executable, str(script), "--curves", "figs", "--output", "merged"], cwd=tmp_path
    )
    assert (tmp_path / "merged" / "fig3b_learning_curves.png").read_bytes().startswith(b"\x89PNG")


@pytest.mark.parametrize(
    ("command", "names"),
    [
        pytest.param(
            ["bench/analysis.py"],
            {
                "gram_rank",
                "gram_dimension",
                "gram_condition",
                "gram_lambda_min",
                "gram_wall_s",
                "optimum_normalised_loss",
                "reinforce_normalised_loss",
                "natural_gradient_normalised_loss",
                "least_squares_normalised_loss",
                "default_basis",
                "default_least_squares_normalised_loss",
            },
            marks=SLOW,
        ),
        pytest.param(
            ["bench/basis_study.py"], {"default_basis", "poly2_optimum_normalised_loss"}, marks=SLOW
        ),
        (["-m", "fbl_drake.analysis.theorem_one"], {"exact_basis_max_input_error"}),
        (
            ["bench/online.py"],
            {
                "eigvalsh_s",
                "d_gain_ms",
                "e_score_ms",
                "heldout_normalised_learned",
                "heldout_normalised_blend_10_100",
                "narrow_heldout_normalised_blend_10_100",
            },
        ),
    ],
)
def test_analysis_scripts_run_in_quick_mode(command, names, tmp_path):
    args = [str(ROOT / c) if c.endswith(".py") else c for c in command]
    assert names <= set(printed_figures([*args, "--quick"], cwd=tmp_path))


@SLOW  # a bench script's run on the arm
def test_basis_study_fits_by_least_squares_whatever_the_systems_learner(tmp_path):
    # The arm's default learner is PPO (100 epochs of 1,250 rollouts); the study's rows are
    # least squares': QUICK's one round of 60 one-step rollouts.
    script = str(ROOT / "bench" / "basis_study.py")
    out = run_script(
        [sys.executable, script, "--quick", "--system", "arm", "--only", "poly1"], tmp_path
    )
    figures = dict(line.split(": ", 1) for line in out.splitlines() if ": " in line)
    assert figures["poly1_least_squares_transitions"] == "60", out
    assert figures["default_basis"] == "poly1", out


def test_usage_analysis_example_runs(tmp_path):
    out = _run_example(USAGE, "fbl_drake.analysis", tmp_path)
    assert "rank 78 of 84" in out
    # sin^2 + cos^2 = 1 named (coefficients in RMS units, to sampling accuracy).
    assert re.search(r"\(sin q2\)\^2 ~ \+1\.6\d \[1\] -(1|0\.9\d+) \[\(cos q2\)\^2\]", out), out
    assert 0 < float(out.strip().splitlines()[-1]) < 1


@SLOW  # PPO and least squares on the arm, tracking, figures
def test_arm_bench_runs_in_quick_mode(tmp_path):
    figures = bench_figures("arm.py", "--quick", "--output", "figs", cwd=tmp_path)
    expected = {
        "wall_s", "transitions_per_s", "normalised_loss", "gap_closed", "tracking_l2_ideal",
        "tracking_l2_nominal", "tracking_l2_learned", "ls_normalised_loss", "tracking_l2_ls",
        "effort_limit_share", "tracking_l2_linear",
    }  # fmt: skip
    assert expected <= set(figures), expected - set(figures)
    assert 0 <= float(figures["effort_limit_share"]) <= 1
    for name in ("fig2b_tracking_error.png", "fig2b_joints.png"):
        assert (tmp_path / "figs" / name).read_bytes().startswith(b"\x89PNG"), name


@SLOW
def test_the_robot_boundary_bench_runs_in_smoke_mode(tmp_path):
    """``bench/robot.py --boundary --smoke``: 300 malformed statuses against a real learner
    and stand-in, the filter's cost, the real-time phase."""
    out = run_script([sys.executable, str(ROOT / "bench" / "robot.py"), "--boundary", "--smoke",
                "--output", str(tmp_path)], cwd=tmp_path)  # fmt: skip
    figures = dict(line.split(": ", 1) for line in out.splitlines() if ": " in line)
    assert figures["fuzz_messages"] == "300" and figures["fuzz_crashes"] == "0"
    assert figures["fuzz_learned_from"] == "0"
    assert figures["fuzz_refused"] == figures["fuzz_expected_refused"] != "0"
    assert float(figures["filter_us_per_replacement"]) > 0
    assert float(figures["filter_replaced_share_near_limit"]) > 0.5
    assert {"latency_p99_ms", "missed_commands", "refused_messages"} <= set(figures)
