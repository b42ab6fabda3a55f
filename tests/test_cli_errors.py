"""What the command line does with errors, run as a user runs it (a subprocess): a config
or file error is one line ``error: ...`` and exit code 2 (``--debug``: its traceback);
any other error keeps its traceback and asks to be reported as a bug."""

import subprocess
import sys

import pytest
from script_helpers import env_with_module

from fbl_drake.checks import ConfigError
from fbl_drake.cli import BUG_HINT
from fbl_drake.experiments.config import apply_section_overrides, load_config
from fbl_drake.plants.arm_effects import ArmEffects
from fbl_drake.robot.robot_config import RobotConfig


def fbl_drake(*argv, env=None, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fbl_drake", *map(str, argv)],
        capture_output=True, text=True, timeout=300, env=env, cwd=cwd,
    )  # fmt: skip


def one_error_line(result: subprocess.CompletedProcess) -> str:
    """The one line of stderr of a run that exited 2 with an error."""
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("learner.rounds=0", "error: learner.rounds must be an integer >= 1, got 0"),
        ("learner=ppo -o learner.epochs=0", "error: learner.epochs must be an integer >= 1"),
        ("learner=reinforce -o learner.sigma=0", "error: learner.sigma must be a finite"),
    ],
)
def test_a_bad_setting_is_named_as_the_user_writes_it(override, message):
    line = one_error_line(fbl_drake("config", "-o", *override.split(" ")))
    assert line.startswith(message), line


@pytest.mark.parametrize(
    ("key", "value"),
    [("rounds", 2), ("holdout_fraction", 0.3)],
)
def test_the_key_a_message_names_is_the_key_that_is_accepted(key, value):
    with pytest.raises(ConfigError, match=f"^learner.{key} must"):
        load_config(overrides=[f"learner.{key}=-1"])
    assert getattr(load_config(overrides=[f"learner.{key}={value}"]).learner, key) == value


def test_a_wrong_type_inside_a_tag_names_its_key(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text('learner: !PPOConfig {epochs: "many"}\n')
    line = one_error_line(fbl_drake("config", "--config", path))
    assert f"config file {path}: learner.epochs must be an integer, got 'many'" in line
    with pytest.raises(ConfigError, match="tracking.duration must be a number, got 'abc'"):
        load_config(overrides=["tracking.duration=abc"])
    with pytest.raises(ConfigError, match="basis.hidden_sizes must be a list of integers"):
        load_config(overrides=["basis=mlp", "basis.hidden_sizes=[a]"])
    with pytest.raises(ConfigError, match="record_transitions must be true or false"):
        load_config(overrides=["record_transitions=maybe"])
    with pytest.raises(ConfigError, match="tracking.bogus is not a setting"):
        load_config(overrides=["tracking.bogus=1"])
    with pytest.raises(ConfigError, match=r"evaluation must be a mapping of its settings \("):
        load_config(overrides=["evaluation=3"])


def test_a_yaml_syntax_error_is_one_line_with_file_line_and_column(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("seed: 3\nnum_steps: [1, 2\nbasis: rbf\n")
    line = one_error_line(fbl_drake("config", "--config", path))
    assert line.startswith(f"error: malformed config file {path}, line 3, column 6: ")
    assert "expected ',' or ']'" in line


def test_debug_shows_the_traceback_of_a_config_error():
    result = fbl_drake("--debug", "config", "-o", "learner.rounds=0")
    assert result.returncode == 1 and "Traceback" in result.stderr
    assert "ConfigError: learner.rounds must be an integer >= 1" in result.stderr
    after = fbl_drake("config", "-o", "learner.rounds=0", "--debug")  # after the command too
    assert after.returncode == 1 and "Traceback" in after.stderr


def test_a_file_error_is_one_line(tmp_path):
    line = one_error_line(fbl_drake("evaluate", tmp_path / "no-such-run"))
    assert "no-such-run" in line


def test_an_error_that_is_not_the_user_s_keeps_its_traceback_and_asks_for_a_report(tmp_path):
    # A real process whose Ray is broken (its import raises ValueError): not a setting of
    # the user's, so not "error: ..." and exit 2.
    env = env_with_module(
        tmp_path / "broken_ray", "ray", 'raise ValueError("a broken installation of ray")\n'
    )
    result = fbl_drake(
        "train", "double-pendulum", "--backend", "ray", "--output", tmp_path / "run",
        "--no-progress", "--no-render", env=env,
    )  # fmt: skip
    assert result.returncode == 1, result.stderr
    assert "Traceback" in result.stderr
    assert "ValueError: a broken installation of ray" in result.stderr
    assert result.stderr.strip().splitlines()[-1] == BUG_HINT
    assert "error: " not in result.stderr.splitlines()[0]


def test_a_bad_epoch_count_names_the_option(tmp_path):
    line = one_error_line(fbl_drake("train", "double-pendulum", "--epochs", "0",
                                    "--output", tmp_path / "run"))  # fmt: skip
    assert line == "error: --epochs must be an integer >= 1, got 0"
    assert not (tmp_path / "run").exists()


def test_a_command_reading_some_sections_names_a_wrongly_typed_key():
    sections = {"arm": ArmEffects(), "robot": RobotConfig()}
    with pytest.raises(ConfigError, match=r"arm\.seed must be an integer, got 'x'"):
        apply_section_overrides(sections, ["arm.seed=x"])
    with pytest.raises(ConfigError, match=r"robot\.bogus is not a setting"):
        apply_section_overrides(sections, ["robot.bogus=1"])


def test_a_bad_option_of_analyse_names_the_option(tmp_path):
    line = one_error_line(fbl_drake("analyse", "probe", "double-pendulum", "--points", "1",
                                    "--output", tmp_path / "out"))  # fmt: skip
    assert line == "error: --points must be an integer >= 5, got 1"
