"""Eq. 2 against hand-computed values, its gradient against finite differences, and its errors."""

import math

import pytest
import torch

from dynaguide.guidance import GoalSet, ObjectiveGuide


def test_eq2_matches_hand_computed_values():
    pos = torch.tensor([[0.0, 0.0], [3.0, 4.0]])
    neg = torch.tensor([[1.0, 0.0]])
    z = torch.tensor([[0.0, 3.0]])
    sigma = 2.0
    # distances: to pos 3 and sqrt(9+1); to neg sqrt(1+9)
    expected = math.log(math.exp(-3 / sigma) + math.exp(-math.sqrt(10) / sigma)) - (-math.sqrt(10) / sigma)
    assert GoalSet(pos, neg, sigma=sigma).score(z).item() == pytest.approx(expected, rel=1e-6)
    # squared distance: 9 and 10 to positives, 10 to the negative
    expected_sq = math.log(math.exp(-9 / sigma) + math.exp(-10 / sigma)) + 10 / sigma
    assert GoalSet(pos, neg, sigma, "squared").score(z).item() == pytest.approx(expected_sq, rel=1e-6)


def test_weights_enter_inside_the_log_sum_exp():
    pos = torch.tensor([[0.0], [2.0]])
    z = torch.tensor([[1.0]])
    got = GoalSet(pos, positive_weights=torch.tensor([1.0, 3.0])).score(z).item()
    assert got == pytest.approx(math.log(1 * math.exp(-1) + 3 * math.exp(-1)))


def test_seek_only_and_avoid_only_have_opposite_preferences():
    bank = torch.zeros(1, 4)
    near, far = torch.zeros(1, 4), torch.ones(1, 4)
    seek, avoid = GoalSet(positives=bank), GoalSet(negatives=bank)
    assert seek.score(near) > seek.score(far)
    assert avoid.score(near) < avoid.score(far)


def test_batch_of_latents_is_scored_per_sample():
    goals = GoalSet(torch.randn(5, 3, 2), torch.randn(2, 3, 2), sigma=0.7)
    z = torch.randn(6, 3, 2)
    batched = goals.score(z)
    assert batched.shape == (6,)
    assert torch.allclose(batched, torch.cat([goals.score(z[i : i + 1]) for i in range(6)]))


def test_gradient_matches_finite_differences():
    torch.manual_seed(0)
    goals = GoalSet(torch.randn(4, 6, dtype=torch.float64), torch.randn(3, 6, dtype=torch.float64), sigma=1.3)
    w = torch.randn(6, 6, dtype=torch.float64)

    def objective(a):  # a stand-in dynamics model: latents = tanh(a W)
        return goals.score(torch.tanh(a.flatten(1) @ w))

    guide = ObjectiveGuide(objective, scale=1.0)
    a = torch.randn(2, 3, 2, dtype=torch.float64)
    grad = guide(a, 0)
    h = 1e-6
    for idx in [(0, 0, 0), (1, 2, 1), (0, 1, 1)]:
        e = torch.zeros_like(a)
        e[idx] = h
        fd = (objective(a + e) - objective(a - e))[idx[0]] / (2 * h)
        assert grad[idx].item() == pytest.approx(fd.item(), rel=1e-5, abs=1e-8)


def test_prediction_on_a_goal_has_a_finite_gradient():
    goals = GoalSet(torch.zeros(1, 3))
    guide = ObjectiveGuide(lambda a: goals.score(a.flatten(1)), scale=1.0)
    assert torch.isfinite(guide(torch.zeros(1, 3, 1), 0)).all()


def test_errors_name_the_problem():
    with pytest.raises(ValueError, match="at least one"):
        GoalSet()
    with pytest.raises(ValueError, match="at least one"):
        GoalSet(positives=torch.zeros(0, 3))
    with pytest.raises(ValueError, match="same encoder"):
        GoalSet(torch.zeros(2, 3), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="NaN"):
        GoalSet(torch.tensor([[0.0, float("nan")]]))
    with pytest.raises(ValueError, match="latent space"):
        GoalSet(torch.zeros(2, 3)).score(torch.zeros(1, 4))
    with pytest.raises(ValueError, match="sigma"):
        GoalSet(torch.zeros(2, 3), sigma=0.0)
    with pytest.raises(ValueError, match="weights"):
        GoalSet(torch.zeros(2, 3), positive_weights=torch.tensor([1.0, -1.0]))


def test_per_sample_banks_score_each_sample_against_its_own_goals():
    banks = torch.randn(3, 5, 4)  # 3 samples, 5 goals each
    neg = torch.randn(3, 2, 4)
    z = torch.randn(3, 4)
    per = GoalSet(banks, neg, sigma=0.8, per_sample=True).score(z)
    for b in range(3):
        assert per[b].item() == pytest.approx(GoalSet(banks[b], neg[b], sigma=0.8).score(z[b : b + 1]).item(), rel=1e-5)
    with pytest.raises(ValueError, match="cover 3 samples"):
        GoalSet(banks, per_sample=True).score(torch.randn(2, 4))
