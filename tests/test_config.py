"""The typed experiment config: defaults, YAML round trip, overrides, and the errors of bad input."""

import dataclasses

import pytest

from fbl_drake.experiments.config import (
    ExperimentConfig,
    dump_config,
    load_config,
)
from fbl_drake.learning.least_squares import LeastSquaresConfig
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
            "basis.kind=polynomial",
            "basis.degree=2",
            "reinforce.learning_rate=0.02",
            "reinforce.sigma_schedule=linear",
            "reinforce.normalize_advantages=false",
            "least_squares.ridge_min=1e-9",
            "tracking.reference=square-wave",
            "tracking.period=2.5",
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
    path.write_text("seed: 7\nbasis:\n  num_functions: 20\n", encoding="utf-8")
    config = load_config(path)
    assert config.seed == 7
    assert config.basis.num_functions == 20
    assert config.basis.kind == "polynomial"  # not in the file: the default
    assert config.reinforce == ReinforceConfig()


def test_overrides_parse_nested_keys_and_yaml_types():
    config = load_config(
        overrides=[
            "seed=3",
            "dt=0.02",
            "reinforce.learning_rate=0.001",
            "reinforce.normalize_advantages=false",
            "least_squares.ridge_min=1e-6",
            "tracking.reference=square-wave",
            "basis.width_scale=2",  # an int where a float is expected is accepted
        ]
    )
    assert config.seed == 3 and isinstance(config.seed, int)
    assert config.dt == pytest.approx(0.02)
    assert config.reinforce.learning_rate == pytest.approx(0.001)
    assert config.reinforce.normalize_advantages is False
    assert config.least_squares.ridge_min == pytest.approx(1e-6)
    assert config.tracking.reference == "square-wave"
    assert config.basis.width_scale == 2.0 and isinstance(config.basis.width_scale, float)
    # Untouched fields keep their defaults.
    defaults = ExperimentConfig()
    assert config.reinforce.epochs == defaults.reinforce.epochs
    assert config.basis.kind == defaults.basis.kind


def test_overrides_apply_after_the_file_and_in_order(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("seed: 1\nreinforce:\n  epochs: 7\n", encoding="utf-8")
    config = load_config(path, ["seed=2", "seed=5", "reinforce.rollouts_per_epoch=3"])
    assert (config.seed, config.reinforce.epochs, config.reinforce.rollouts_per_epoch) == (5, 7, 3)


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


def test_malformed_yaml_file_raises_value_error_naming_the_file(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("seed: [1, 2\nlearner: reinforce\n", encoding="utf-8")
    with pytest.raises(ValueError, match="broken.yaml"):
        load_config(path)


def test_a_yaml_file_that_is_not_a_mapping_is_rejected(tmp_path):
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n", encoding="utf-8")
    with pytest.raises(ValueError, match="list.yaml"):
        load_config(path)


def test_unknown_key_in_a_file_is_rejected(tmp_path):
    path = tmp_path / "typo.yaml"
    path.write_text("reinforce:\n  learning_rat: 0.1\n", encoding="utf-8")
    with pytest.raises(ValueError, match="learning_rat"):
        load_config(path)


def test_invalid_values_in_a_file_are_rejected(tmp_path):
    path = tmp_path / "neg.yaml"
    path.write_text("tracking:\n  period: -1.0\n", encoding="utf-8")
    with pytest.raises(ValueError, match="tracking.period"):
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
    # Read by polynomials only, as basis.degree is: an RBF override leaves it set.
    assert load_config(overrides=["basis.kind=rbf", "basis.cos_degree=1"]).basis.kind == "rbf"
