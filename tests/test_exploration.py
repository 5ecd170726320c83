"""The DQN loop's epsilon schedules, against their formulas written out here."""

import math

import pytest
from torchrl.data import Categorical

from torchrl_simmetric.dqn.exploration import ExponentialEGreedyModule, make_egreedy


def _eps_after(module, steps, chunk):
    for _ in range(steps // chunk):
        module.step(chunk)
    return float(module.eps)


@pytest.mark.slow
@pytest.mark.parametrize("chunk", [1, 16])
def test_exponential_schedule_follows_the_released_formula(chunk):
    module = make_egreedy(Categorical(4), eps_init=0.9, eps_end=0.2, eps_steps=10_000, schedule="exponential")
    assert float(module.eps) == pytest.approx(0.9)
    seen = 0
    for t in (16, 1_024, 10_000, 30_000):
        _eps_after(module, t - seen, chunk)
        seen = t
        assert float(module.eps) == pytest.approx(0.2 + 0.7 * math.exp(-t / 10_000), abs=1e-6)


def test_linear_schedule_is_the_papers():
    module = make_egreedy(Categorical(4), eps_init=0.9, eps_end=0.2, eps_steps=100)
    assert _eps_after(module, 50, 10) == pytest.approx(0.55, abs=1e-5)
    assert _eps_after(module, 200, 10) == pytest.approx(0.2, abs=1e-6)


def test_exponential_schedule_resumes_from_its_state_dict():
    a = ExponentialEGreedyModule(Categorical(4), 0.9, 0.2, 1_000)
    a.step(700)
    b = ExponentialEGreedyModule(Categorical(4), 0.9, 0.2, 1_000)
    b.load_state_dict(a.state_dict())
    a.step(300)
    b.step(300)
    assert float(a.eps) == float(b.eps) == pytest.approx(0.2 + 0.7 * math.exp(-1.0), abs=1e-6)


@pytest.mark.parametrize(
    "kwargs, phrase",
    [
        (dict(eps_init=3.0, eps_end=0.2, eps_steps=10), "eps_init must lie in"),
        (dict(eps_init=0.9, eps_end=-0.1, eps_steps=10), "eps_end must lie in"),
        (dict(eps_init=0.2, eps_end=0.9, eps_steps=10), "must not exceed eps_init"),
        (dict(eps_init=0.9, eps_end=0.2, eps_steps=0), "eps_steps must be a positive integer"),
        (dict(eps_init=0.9, eps_end=0.2, eps_steps=10, schedule="cosine"), "schedule must be one of"),
    ],
)
def test_bad_schedules_are_refused(kwargs, phrase):
    with pytest.raises(ValueError, match=phrase):
        make_egreedy(Categorical(4), **kwargs)
