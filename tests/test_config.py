"""The typed experiment config: defaults, YAML round trip, overrides, and the errors of bad input."""

import dataclasses
import re

import pytest

from fbl_drake.experiments.config import (
    SYSTEMS,
    ExperimentConfig,
    MlpConfig,
    PolynomialConfig,
    RbfConfig,
    SquareWaveConfig,
    dump_config,
    load_config,
    with_epochs,
)
from fbl_drake.learning.least_squares import LeastSquaresConfig
from fbl_drake.learning.natural_gradient import NaturalGradientConfig
from fbl_drake.learning.ppo import PPOConfig
from fbl_drake.learning.reinforce import ReinforceConfig


def test_defaults_validate_and_equal_the_dataclass_defaults():
    config = load_config()
    assert config == ExperimentConfig()
    assert config.validate() is config
    ReinforceConfig().validate()
    LeastSquaresConfig().validate()


def test_dump_then_load_gives_an_equal_config(tmp_path):
    config = load_config(
        overrides=[
            "seed=9",
            "learner=reinforce",
            "basis=polynomial",
            "basis.degree=2",
            "basis.cos_degree=null",
            "learner.learning_rate=0.02",
            "learner.sigma_schedule=linear",
            "learner.normalize_advantages=false",
            "tracking.reference=square-wave",
            "tracking.reference.period=2.5",
        ]
    )
    path = tmp_path / "config.yaml"
    path.write_text(dump_config(config), encoding="utf-8")
    loaded = load_config(path)
    assert loaded == config
    assert dataclasses.asdict(loaded) == dataclasses.asdict(config)
    # And the defaults survive the round trip too.
    path.write_text(dump_config(ExperimentConfig()), encoding="utf-8")
    assert load_config(path) == ExperimentConfig()


def test_a_partial_file_keeps_the_other_defaults(tmp_path):
    path = tmp_path / "partial.yaml"
    path.write_text("seed: 7\nbasis:\n  degree: 3\n", encoding="utf-8")
    config = load_config(path)
    assert config.seed == 7
    assert config.basis.degree == 3
    assert config.basis == PolynomialConfig(degree=3)  # the rest: the default
    assert config.learner == LeastSquaresConfig()


def test_overrides_parse_nested_keys_and_yaml_types():
    config = load_config(
        overrides=[
            "seed=3",
            "dt=0.02",
            "learner=reinforce",
            "learner.learning_rate=0.001",
            "learner.normalize_advantages=false",
            "tracking.reference=square-wave",
            "basis=rbf",
            "basis.width_scale=2",  # an int where a float is expected is accepted
        ]
    )
    assert config.seed == 3 and isinstance(config.seed, int)
    assert config.dt == pytest.approx(0.02)
    assert config.learner.learning_rate == pytest.approx(0.001)
    assert config.learner.normalize_advantages is False
    assert config.tracking.reference == SquareWaveConfig()
    assert config.basis.width_scale == 2.0 and isinstance(config.basis.width_scale, float)
    # Untouched fields keep their defaults.
    assert config.learner.epochs == ReinforceConfig().epochs
    assert config.basis.num_functions == RbfConfig().num_functions
    assert load_config(overrides=["learner.ridge_min=1e-6"]).learner.ridge_min == 1e-6


def test_overrides_apply_after_the_file_and_in_order(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("seed: 1\nlearner: !ReinforceConfig\n  epochs: 7\n", encoding="utf-8")
    config = load_config(path, ["seed=2", "seed=5", "learner.rollouts_per_epoch=3"])
    assert (config.seed, config.learner.epochs, config.learner.rollouts_per_epoch) == (5, 7, 3)


@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("bogus=1", "bogus"),
        ("basis.bogus=1", "bogus"),
        ("seed=abc", "abc"),
        ("seed=3.5", "seed"),
        ("seed=[1, 2]", "seed"),
        ("dt=fast", "fast"),
        ("reinforce.normalize_advantages=maybe", "maybe"),
        ("basis.kind=fourier", "fourier"),
        ("learner=sac", "sac"),
        ("system=cartpole", "cartpole"),
        ("tracking.reference=triangle", "triangle"),
        ("dt=-0.1", "-0.1"),
        ("dt=.nan", "nan"),
        ("tracking.period=-1", "tracking.period"),
        ("tracking.period=-1", "-1"),
        ("num_steps=0", "num_steps"),
        ("rate_limit=-1", "rate_limit"),
        ("reinforce.sigma=0", "reinforce.sigma"),
        ("reinforce.optimizer=rmsprop", "rmsprop"),
        ("least_squares.holdout_fraction=1.5", "holdout_fraction"),
        ("seed", "KEY=VALUE"),
        ("basis.num_functions=0", "basis.num_functions"),
        ("basis.cos_degree=-1", "basis.cos_degree"),
        ("basis.cos_degree=two", "two"),
    ],
)
def test_bad_overrides_raise_value_error_naming_the_value(override, named):
    with pytest.raises(ValueError) as info:
        load_config(overrides=[override])
    assert named in str(info.value), str(info.value)


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        (["learner=reinforce", "learner.normalize_advantages=maybe"], "maybe"),
        (["basis=fourier"], "fourier"),
        (["learner=!SacConfig {}"], "SacConfig"),
        (["learner=reinforce", "learner.sigma=0"], "learner.sigma"),
        (["learner=reinforce", "learner.optimizer=rmsprop"], "rmsprop"),
        (["learner.holdout_fraction=1.5"], "holdout_fraction"),
        (["tracking.reference=square-wave", "tracking.reference.period=-1"], "-1"),
        (["tracking.reference=square-wave", "tracking.reference.period=-1"], "reference.period"),
        (["basis=rbf", "basis.num_functions=1"], "basis.num_functions"),
        (["basis=rbf", "basis.num_state_samples=10"], "basis.num_state_samples"),
        (["basis=mlp", "basis.hidden_sizes=[]"], "basis.hidden_sizes"),
        (["tracking.duration=0"], "tracking.duration"),
        (["evaluation.every=0"], "evaluation.every"),
    ],
)
def test_bad_tagged_settings_raise_value_error_naming_them(overrides, named):
    with pytest.raises(ValueError) as info:
        load_config(overrides=overrides)
    assert named in str(info.value), str(info.value)


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        (["learner.epochs=3"], "learner.epochs does not apply to the least-squares learner"),
        (["basis.num_functions=20"], "basis.num_functions does not apply to the polynomial"),
        (["basis=mlp", "basis.degree=2"], "basis.degree does not apply to the mlp basis"),
        (["basis.hidden_sizes=[8]"], "-o basis=mlp"),
        (
            ["system=quadrotor", "tracking.reference.amplitude=1"],
            "tracking.reference.amplitude does not apply to the figure-eight reference",
        ),
        (["tracking.reference.period=2"], "-o tracking.reference=square-wave"),
    ],
)
def test_a_setting_that_does_not_apply_is_rejected_saying_where_it_does(overrides, named):
    with pytest.raises(ValueError, match=re.escape(named)):
        load_config(overrides=overrides)


@pytest.mark.parametrize(
    ("override", "says"),
    [
        ("ppo.epochs=7", "-o learner=ppo -o learner.epochs=7"),
        ("ppo.epochs=7", "learner: !PPOConfig {epochs: 7}"),
        ("least_squares.rounds=2", "-o learner=least-squares -o learner.rounds=2"),
        ("natural_gradient.damping=0.1", "learner: !NaturalGradientConfig {damping: 0.1}"),
        ("basis.kind=rbf", "-o basis=rbf"),
        ("basis.kind=mlp", "basis: !MlpConfig {}"),
        ("tracking.amplitude=0.3", "-o tracking.reference.amplitude=0.3"),
        ("tracking.period=2", "tracking: {reference: !SquareWaveConfig {period: 2}}"),
    ],
)
def test_an_old_style_override_says_how_to_write_it_now(override, says):
    with pytest.raises(ValueError, match=re.escape(says)):
        load_config(overrides=[override])


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("reinforce:\n  epochs: 7\n", "learner: !ReinforceConfig {epochs: 7}"),
        ("learner: ppo\nppo:\n  epochs: 7\n", "no `learner: ppo` beside it"),
        ("basis:\n  kind: rbf\n  num_functions: 20\n", "basis: !RbfConfig {num_functions: 20}"),
        (
            "system: quadrotor\ntracking:\n  reference: figure-eight\n  amplitude: 1.0\n",
            "figure-eight: none",
        ),
        (
            "tracking:\n  reference: square-wave\n  period: 2.5\n",
            "tracking: {reference: !SquareWaveConfig {period: 2.5}}",
        ),
    ],
)
def test_an_old_style_file_says_how_to_write_it_now(tmp_path, text, says):
    path = tmp_path / "old.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=re.escape(says)) as info:
        load_config(path)
    assert "old.yaml" in str(info.value)


def test_a_tag_or_a_name_chooses_a_kind_and_dotted_keys_set_the_one_in_use(tmp_path):
    # A name: the system's settings of that kind (the arm's least squares, not the class's).
    arm = load_config(overrides=["system=arm", "learner=least-squares", "learner.rounds=1"])
    assert arm.learner == LeastSquaresConfig(rounds=1, rollouts_per_round=41667)
    assert arm.basis == PolynomialConfig(degree=2)  # the basis least squares uses on the arm
    # A tagged value merges into the same kind field by field, on the command line and in a
    # file; an untagged mapping sets settings of the kind in use.
    tagged = load_config(overrides=["system=arm", "learner=!PPOConfig {epochs: 7}"])
    assert tagged.learner == PPOConfig(epochs=7, rollouts_per_epoch=1250)
    path = tmp_path / "arm.yaml"
    path.write_text("system: arm\nlearner:\n  epochs: 7\nbasis:\n  hidden_sizes: [8]\n")
    config = load_config(path)
    assert config.learner == PPOConfig(epochs=7, rollouts_per_epoch=1250)
    assert config.basis == MlpConfig(hidden_sizes=[8])
    path.write_text("learner: !NaturalGradientConfig {epochs: 3}\n")
    assert load_config(path).learner == NaturalGradientConfig(epochs=3)
    assert load_config(path).learner_name == "natural-gradient"
    # A file's kind, then an override of another kind: the override's, from its defaults.
    assert load_config(path, ["learner=reinforce"]).learner == ReinforceConfig()
    assert load_config(overrides=["basis=rbf", "basis=polynomial"]).basis == PolynomialConfig()


def test_epochs_set_each_learners_own_budget():
    assert with_epochs(load_config(), 2).learner == LeastSquaresConfig(rounds=2)
    ppo = with_epochs(load_config(overrides=["system=arm"]), 4).learner
    assert (ppo.epochs, ppo.rollouts_per_epoch) == (4, 1250)
    with pytest.raises(ValueError, match="epochs"):
        with_epochs(load_config(overrides=["learner=reinforce"]), 0)


#: Each system's default runs, as the config before tagged settings resolved them
#: (load_config(overrides=["system=S", "learner=L"]) of the code before): learner settings
#: that differ from the class's, the basis and the reference.
DEFAULT_RUNS = {
    ("double-pendulum", "least-squares"): ({}, PolynomialConfig(), "sinusoid"),
    # The policy-gradient learners on the bases their defaults were measured on
    # (docs/defaults.md).
    ("double-pendulum", "reinforce"): ({}, RbfConfig(), "sinusoid"),
    ("double-pendulum", "ppo"): ({}, MlpConfig(), "sinusoid"),
    ("double-pendulum", "natural-gradient"): ({}, RbfConfig(), "sinusoid"),
    ("quadrotor", "least-squares"): (
        {"rollouts_per_round": 250},
        PolynomialConfig(degree=3, cos_degree=None),
        "figure-eight",
    ),
    ("quadrotor", "reinforce"): (
        {
            "sigma": 1.0,
            "sigma_final": 1.0,
            "optimizer": "sgd",
            "learning_rate": 1e-3,
            "antithetic": True,
        },
        PolynomialConfig(degree=3, cos_degree=None),
        "figure-eight",
    ),
    ("quadrotor", "ppo"): ({"dtype": "float32"}, MlpConfig(hidden_sizes=[64, 64]), "figure-eight"),
    ("quadrotor", "natural-gradient"): (
        {},
        PolynomialConfig(degree=3, cos_degree=None),
        "figure-eight",
    ),
    ("arm", "least-squares"): (
        {"rounds": 3, "rollouts_per_round": 41667},
        PolynomialConfig(degree=2, cos_degree=1),
        "square-wave",
    ),
    ("arm", "reinforce"): (
        {
            "epochs": 100,
            "rollouts_per_epoch": 1250,
            "sigma": 1.0,
            "sigma_final": 1.0,
            "learning_rate": 1e-3,
            "antithetic": True,
        },
        MlpConfig(hidden_sizes=[128, 128]),
        "square-wave",
    ),
    ("arm", "ppo"): (
        {"epochs": 100, "rollouts_per_epoch": 1250},
        MlpConfig(hidden_sizes=[128, 128]),
        "square-wave",
    ),
    ("arm", "natural-gradient"): (
        {"epochs": 100, "rollouts_per_epoch": 1250, "antithetic": True},
        PolynomialConfig(degree=2, cos_degree=1),
        "square-wave",
    ),
}


@pytest.mark.parametrize(("system", "learner"), sorted(DEFAULT_RUNS))
def test_each_systems_default_runs_resolve_as_before(system, learner):
    config = load_config(overrides=[f"system={system}", f"learner={learner}"])
    settings, basis, reference = DEFAULT_RUNS[system, learner]
    assert config.learner == dataclasses.replace(type(config.learner)(), **settings)
    assert config.learner_name == learner
    assert config.basis == basis and config.tracking.reference.name == reference
    top = {
        "double-pendulum": (0.5, 0.05, 5, 0.5, 1e-4, 1.0, 10.0, 10.0),
        "quadrotor": (0.6, 0.01, 25, 1.0, 1e-4, 1.0, 20.0, 10.0),
        "arm": (1.0, 0.05, 1, 0.5, 1e-3, 3.0, 20.0, 30.0),
    }[system]
    assert (
        config.nominal_scale,
        config.dt,
        config.num_steps,
        config.rate_limit,
        config.integrator_accuracy,
        config.virtual_input_radius,
        config.tracking.duration,
        config.tracking.state_cost,
    ) == top
    if system == "arm":
        assert config.tracking.reference == SquareWaveConfig(amplitude=0.25, period=5.0)
        assert config.arm.joint_range == 0.5
    default = load_config(overrides=[f"system={system}"])
    assert default.learner_name == ("ppo" if system == "arm" else "least-squares")


@pytest.mark.parametrize("system", sorted(SYSTEMS))
def test_the_printed_config_shows_every_tag_and_only_what_applies(system, tmp_path):
    config = load_config(overrides=[f"system={system}"])
    text = dump_config(config)
    for line in ("learner: !", "basis: !", "  reference: !"):
        assert any(row.startswith(line) for row in text.splitlines()), (line, text)
    assert ("attitude:" in text) == (system == "quadrotor")
    assert ("\narm:" in text) == (system in ("arm", "arm-hand"))  # arm-hand reads arm too
    path = tmp_path / "config.yaml"
    path.write_text(text, encoding="utf-8")
    assert load_config(path) == config


def test_a_setting_of_another_plant_family_is_rejected():
    with pytest.raises(ValueError, match="attitude applies to system quadrotor only"):
        load_config(overrides=["attitude=rigid-body"])
    with pytest.raises(ValueError, match="arm applies to system arm only"):
        load_config(overrides=["arm.seed=3"])
    assert load_config(overrides=["system=quadrotor", "attitude=rigid-body"]).validate()


@pytest.mark.parametrize(
    ("name", "text", "named"),
    [
        ("broken.yaml", "seed: [1, 2\nlearner: reinforce\n", "broken.yaml"),  # malformed YAML
        ("list.yaml", "- 1\n- 2\n", "list.yaml"),  # not a mapping
        ("typo.yaml", "reinforce:\n  learning_rat: 0.1\n", "learning_rat"),  # unknown key
        ("tagged.yaml", "learner: !ReinforceConfig\n  learning_rat: 0.1\n", "learning_rat"),
        ("neg.yaml", "tracking:\n  period: -1.0\n", "tracking.period"),  # an old-style value
        (
            "neg.yaml",
            "tracking:\n  reference: !SquareWaveConfig {period: -1.0}\n",
            "tracking.reference.period",
        ),
    ],
)
def test_a_bad_file_is_rejected_naming_it_or_its_key(tmp_path, name, text, named):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=named):
        load_config(path)


def test_missing_file_raises_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.yaml"):
        load_config(tmp_path / "nope.yaml")


@pytest.mark.parametrize(
    "template",
    [
        'seed: !!python/object/apply:os.system ["touch {marker}"]\n',
        '!!python/object/apply:os.system ["touch {marker}"]\n',
        'basis: !!python/object/new:os.system ["touch {marker}"]\n',
    ],
)
def test_python_object_tags_in_a_file_are_rejected_without_running(tmp_path, template):
    marker = tmp_path / "MARKER"
    path = tmp_path / "evil.yaml"
    path.write_text(template.format(marker=marker), encoding="utf-8")
    with pytest.raises(ValueError, match="evil.yaml"):
        load_config(path)
    assert not marker.exists(), "loading a config executed code"


def test_python_object_tag_in_an_override_is_rejected_without_running(tmp_path):
    marker = tmp_path / "MARKER"
    with pytest.raises(ValueError, match="seed"):
        load_config(overrides=[f'seed=!!python/object/apply:os.system ["touch {marker}"]'])
    assert not marker.exists(), "parsing an override executed code"


def test_malformed_yaml_in_an_override_raises_value_error():
    # Regression: a YAML syntax error in an override value once escaped as a yaml.YAMLError.
    with pytest.raises(ValueError, match=r"seed=\[1,"):
        load_config(overrides=["seed=[1,"])


def test_config_dataclasses_hold_no_mutable_shared_defaults():
    first, second = ExperimentConfig(), ExperimentConfig()
    for field in dataclasses.fields(ExperimentConfig):
        value = getattr(first, field.name)
        if dataclasses.is_dataclass(value):
            assert value is not getattr(second, field.name), field.name


def test_an_empty_config_file_is_rejected_with_a_clear_message(tmp_path):
    path = tmp_path / "empty.yaml"
    path.write_text("\n", encoding="utf-8")
    with pytest.raises(ValueError, match="empty"):
        load_config(path)


def test_cos_degree_is_a_polynomial_setting():
    assert load_config(overrides=["basis.cos_degree=1"]).basis.cos_degree == 1
    assert load_config().basis.cos_degree == 1  # the double pendulum's default
    quadrotor = load_config(overrides=["system=quadrotor"])
    assert (quadrotor.basis.degree, quadrotor.basis.cos_degree) == (3, None)
    assert load_config(overrides=["basis.cos_degree=null"]).basis.cos_degree is None
    # Read by polynomials only, as basis.degree is: an RBF basis has no such setting.
    assert load_config(overrides=["basis=rbf"]).basis.kind == "rbf"
    with pytest.raises(ValueError, match="basis.cos_degree does not apply to the rbf basis"):
        load_config(overrides=["basis=rbf", "basis.cos_degree=1"])
