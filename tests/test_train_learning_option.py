"""``locirl train --learning KEY=VALUE``: the weights of the learning signal E from the command line."""

import numpy as np
import pytest

from locirl_hw.learning.train import TrainConfig, train
from locirl_hw.params import LearningParams, parse_overrides


def test_parse_learning_overrides():
    assert parse_overrides([], LearningParams) == {}
    assert parse_overrides(["beta=25", "gamma=120.5", "beta=10"], LearningParams) == {"beta": 10.0, "gamma": 120.5}
    lp = LearningParams().with_overrides(parse_overrides(["beta=0"], LearningParams))
    assert lp == LearningParams(alpha=50.0, beta=0.0, gamma=100.0)
    assert LearningParams().with_overrides({}) == LearningParams()  # the paper's 50, 50, 100 stay the default
    for bad, match in (
        ("delta=1", "KEY one of alpha, beta, gamma"),
        ("beta", "KEY one of"),
        ("beta=many", "expected a number"),
        ("beta=", "expected a number"),
    ):
        with pytest.raises(ValueError, match=match):
            parse_overrides([bad], LearningParams)
    for value in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="learning.beta must be a finite number >= 0"):
            LearningParams(beta=value)


def _train_cli(out, *extra):
    from locirl_hw.cli import main

    return main(
        [
            "train",
            "--steps-per-layer",
            "50",
            "--worlds",
            "4",
            "--quiet",
            "--validation-episodes",
            "2",
            "--out",
            str(out),
            *extra,
        ]
    )


def test_train_cli_records_the_learning_weights(tmp_path):
    from locirl_hw.tables.format import read_header

    default, reward = tmp_path / "default.lcrt", tmp_path / "beta.lcrt"
    assert _train_cli(default) == 0
    assert _train_cli(reward, "--learning", "beta=25", "--learning", "gamma=120") == 0
    assert read_header(default)[0]["learning"] == {"alpha": 50.0, "beta": 50.0, "gamma": 100.0}
    assert read_header(reward)[0]["learning"] == {"alpha": 50.0, "beta": 25.0, "gamma": 120.0}


@pytest.mark.parametrize(
    "bad, message",
    [
        ("delta=1", "--learning: expected KEY=VALUE with KEY one of alpha, beta, gamma"),
        ("beta=high", "--learning: beta: expected a number"),
        ("beta=-5", "--learning: learning.beta must be a finite number >= 0"),
        ("gamma=inf", "--learning: learning.gamma must be a finite number >= 0"),
    ],
)
def test_train_cli_refuses_a_wrong_learning_weight(tmp_path, capsys, bad, message):
    out = tmp_path / "t.lcrt"
    assert _train_cli(out, "--learning", bad) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_the_weights_reach_the_trainer():
    # two robots on crossing courses (layer 2 onward): beta weighs d_r, so beta=0 learns other scores
    kw = dict(steps_per_layer=(300, 600, 600, 600), n_worlds=16, checkpoints=0, candidates=1, seed=1)
    a, _ = train(TrainConfig(**kw))
    b, _ = train(TrainConfig(learning=LearningParams(beta=0.0), **kw))
    assert not np.array_equal(a.scores, b.scores)
