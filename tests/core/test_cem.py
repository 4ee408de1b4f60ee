"""CEM (paper §IV-E, Table VII): finds a known optimum; elites, warm start, std floor and action bounds
behave as specified; bad configs name the field."""

import pytest
import torch
from pydantic import ValidationError

from hjepa_core.configs.planner import CEMConfig, PlannerConfig
from hjepa_core.evaluation.evaluate import torch_threads
from hjepa_core.planning.cem import CEM, bound_actions, refit, shift


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Planning's small batched ops run fastest on one thread; on a shared CPU more can be many times slower."""
    with torch_threads(1):
        yield


H, A = 5, 4


def quadratic(target):
    return lambda actions: -((actions - target) ** 2).sum(dim=(1, 2))


def test_table_vii_defaults():
    cfg = PlannerConfig().cem
    assert (cfg.samples, cfg.elites, cfg.iterations, cfg.horizon) == (64, 4, 3, 8)


def test_cem_finds_the_minimum_of_a_quadratic():
    target = torch.linspace(-0.6, 0.6, H * A).reshape(H, A)
    cfg = CEMConfig(samples=256, elites=16, iterations=15, horizon=H, std_init=0.5, std_floor=0.0, action_norm_bound=None)
    cem = CEM(cfg, A)
    cem.reset(seed=3)
    best = cem.plan(quadratic(target))
    assert best.shape == (H, A)
    assert (best - target).abs().max() < 0.05


def test_refit_uses_exactly_the_elites_and_floors_the_std():
    candidates = torch.arange(10.0).reshape(10, 1, 1).expand(10, 2, 3).clone()
    scores = torch.tensor([0.0, 9, 1, 8, 2, 7, 3, 6, 4, 5])  # best three: indices 1, 3, 5 -> values 1, 3, 5
    mean, std = refit(candidates, scores, elites=3, std_floor=0.0)
    assert torch.allclose(mean, torch.full((2, 3), 3.0))
    assert torch.allclose(std, torch.full((2, 3), torch.tensor([1.0, 3.0, 5.0]).std(unbiased=False).item()))
    candidates[:] = 1.0  # identical elites: the std would be 0 without the floor
    _, std = refit(candidates, scores, elites=3, std_floor=0.07)
    assert torch.allclose(std, torch.full((2, 3), 0.07))


def test_the_mean_after_planning_is_the_shifted_elite_mean():
    cfg = CEMConfig(samples=32, elites=4, iterations=1, horizon=H, action_norm_bound=None)
    cem = CEM(cfg, A)
    cem.reset(seed=0)
    seen = []

    def score(actions):
        seen.append(actions.clone())
        return -actions[:, :, 0].sum(1)  # prefers negative first coordinates

    cem.plan(score)
    elite_mean, _ = refit(seen[0], score(seen[0]), cfg.elites, cfg.std_floor)
    assert torch.allclose(cem.mean, shift(elite_mean))
    assert torch.equal(cem.mean[-1], torch.zeros(A))
    assert cem.mean[:, 0].mean() < -0.2  # the refit moved toward the preferred region


@pytest.mark.parametrize("warm_start", [True, False])
def test_warm_start_samples_around_the_shifted_previous_mean(warm_start):
    # A tiny std makes every candidate sit on the mean, so the first samples of step 2 reveal where it started.
    cfg = CEMConfig(samples=8, elites=2, iterations=2, horizon=H, std_init=1e-4, std_floor=0.0,
                    action_norm_bound=None, warm_start=warm_start)
    cem = CEM(cfg, A)
    cem.reset(seed=1)
    cem.mean = torch.full((H, A), 0.3)  # as if an earlier step had converged here
    first_step = []
    cem.plan(lambda a: (first_step.append(a.clone()), -a.pow(2).sum((1, 2)))[1])
    second_step = []
    kept_mean = cem.mean.clone()
    cem.plan(lambda a: (second_step.append(a.clone()), -a.pow(2).sum((1, 2)))[1])
    start = second_step[0].mean(0)
    if warm_start:
        assert torch.allclose(first_step[0].mean(0), torch.full((H, A), 0.3), atol=1e-3)
        assert torch.allclose(start, kept_mean, atol=1e-3)
        assert torch.allclose(start[:-1], torch.full((H - 1, A), 0.3), atol=1e-3)  # shifted by one step
        assert torch.allclose(start[-1], torch.zeros(A), atol=1e-3)  # freed last step starts at zero
    else:
        assert torch.allclose(start, torch.zeros(H, A), atol=1e-3)


def test_actions_stay_in_the_box_and_within_the_norm_bound():
    raw = torch.randn(100, H, A, generator=torch.Generator().manual_seed(0)) * 3
    bounded = bound_actions(raw, 1.0)
    assert bounded.abs().max() <= 1.0
    assert bounded.norm(dim=-1).max() <= 1.0 + 1e-6
    small = torch.full((1, 1, A), 0.1)
    assert torch.equal(bound_actions(small, 1.0), small)  # inside the bound: untouched
    cfg = CEMConfig(samples=64, elites=4, iterations=2, horizon=H, std_init=2.0, action_norm_bound=0.5)
    cem = CEM(cfg, A)
    best = cem.plan(lambda a: a.sum((1, 2)))  # wants the largest actions possible
    assert best.norm(dim=-1).max() <= 0.5 + 1e-6


def test_same_seed_same_plan_and_another_seed_another():
    cfg = CEMConfig(horizon=H)

    def plan(seed):
        cem = CEM(cfg, A)
        cem.reset(seed)
        return cem.plan(quadratic(torch.full((H, A), 0.2)))

    assert torch.equal(plan(5), plan(5))
    assert not torch.equal(plan(5), plan(6))


@pytest.mark.parametrize(
    "fields, name",
    [
        ({"samples": 4, "elites": 5}, "elites"),
        ({"horizon": 0}, "horizon"),
        ({"iterations": 0}, "iterations"),
        ({"std_init": 0.1, "std_floor": 0.2}, "std_floor"),
        ({"action_norm_bound": 0.0}, "action_norm_bound"),
    ],
)
def test_bad_cem_configs_name_the_field(fields, name):
    with pytest.raises(ValidationError) as err:
        PlannerConfig(cem=fields)
    assert name in str(err.value)


def test_unknown_planner_fields_and_kinds_are_rejected():
    with pytest.raises(ValidationError, match="kind"):
        PlannerConfig(kind="greedy")
    with pytest.raises(ValidationError, match="samplez"):
        PlannerConfig(cem={"samplez": 3})
    with pytest.raises(ValidationError, match="distance"):
        PlannerConfig(objective={"distance": "cosine"})


def test_the_mpc_has_cem_defaults_of_its_own():
    """The manual MPC's CEM is one named object, apart from the learned planners' Table VII defaults; each
    planner config gets its own copy of it."""
    from hjepa_core.configs.planner import MPC_CEM

    planner = PlannerConfig()
    assert planner.mpc.cem == MPC_CEM != planner.cem == CEMConfig()
    assert (MPC_CEM.samples, MPC_CEM.elites, MPC_CEM.iterations, MPC_CEM.horizon, MPC_CEM.std_init) == (128, 8, 4, 15, 0.6)
    planner.mpc.cem.samples = 16
    assert MPC_CEM.samples == PlannerConfig().mpc.cem.samples == 128
