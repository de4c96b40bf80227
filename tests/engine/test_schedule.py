"""BudgetCosine / RunClock: the rate against the closed form, the clock's two budgets, resume, the loop."""

from __future__ import annotations

import math

import pytest
import torch
from conftest import compose_train

from hvnet.engine.schedule import BudgetCosine, RunClock, budget_cosine_factor


def _opt(lr=1e-3, groups=1):
    return torch.optim.Adam([{"params": [torch.nn.Parameter(torch.zeros(1))]} for _ in range(groups)], lr=lr)


@pytest.mark.parametrize("p", [0.0, 0.1, 0.25, 0.5, 0.9, 1.0])
def test_rate_is_the_closed_form_cosine(p):
    base, eta = 2e-3, 1e-5
    opt = _opt(base, groups=2)
    s = BudgetCosine(opt, eta_min=eta)
    s.set_progress(p)
    want = eta + (base - eta) * 0.5 * (1 + math.cos(math.pi * p))
    assert [g["lr"] for g in opt.param_groups] == pytest.approx([want, want], rel=1e-12)
    assert s.get_last_lr() == pytest.approx([want, want], rel=1e-12)


def test_warmup_ramps_then_anneals_and_progress_never_goes_back():
    assert budget_cosine_factor(0.0, 0.1) == pytest.approx(0.1)
    assert budget_cosine_factor(0.05, 0.1) == pytest.approx(0.55)
    assert budget_cosine_factor(0.1, 0.1) == pytest.approx(1.0)
    assert budget_cosine_factor(0.55, 0.1) == pytest.approx(0.5)  # the anneal's midpoint over [0.1, 1]
    assert budget_cosine_factor(1.0, 0.1) == pytest.approx(0.0, abs=1e-15)
    assert budget_cosine_factor(7.0) == budget_cosine_factor(1.0)  # clipped
    opt = _opt()
    s = BudgetCosine(opt, eta_min=0.0)
    s.set_progress(0.6)
    s.set_progress(0.2)
    assert s.progress == 0.6
    opt.step()
    s.step()  # the loop's per-epoch step keeps the rate of the current progress
    assert opt.param_groups[0]["lr"] == pytest.approx(1e-3 * 0.5 * (1 + math.cos(0.6 * math.pi)))


def test_clock_takes_whichever_budget_is_further_along():
    c = RunClock(total_steps=100, start=10.0, budget_s=60.0)
    assert c(25, now=10.0 + 6.0) == pytest.approx(0.25)  # steps ahead of time (0.1)
    assert c(25, now=10.0 + 30.0) == pytest.approx(0.5)  # time ahead of steps
    assert c(25, now=10.0 + 600.0) == 1.0
    assert RunClock(total_steps=100, start=0.0)(40, now=1e9) == pytest.approx(0.4)  # no budget: steps only
    resumed = RunClock(total_steps=100, start=0.0, budget_s=60.0, start_progress=0.5)
    assert resumed(0, now=30.0) == pytest.approx(0.75)  # the rest of the schedule over the new budget


def test_state_dict_round_trip_keeps_progress_and_rate():
    a = BudgetCosine(_opt(), eta_min=1e-6, warmup=0.05)
    a.set_progress(0.37)
    opt_b = _opt()
    b = BudgetCosine(opt_b, eta_min=1e-6, warmup=0.05)
    b.load_state_dict(a.state_dict())
    assert b.progress == pytest.approx(0.37)
    b.set_progress(b.progress)
    assert opt_b.param_groups[0]["lr"] == pytest.approx(a.get_last_lr()[0])


@pytest.mark.parametrize(
    "kw, match", [({"eta_min": -1.0}, "eta_min"), ({"warmup": 1.0}, "warmup"), ({"warmup": "x"}, "warmup")]
)
def test_bad_settings_are_named(kw, match):
    with pytest.raises(ValueError, match=match):
        BudgetCosine(_opt(), **kw)


def test_training_loop_anneals_per_step_to_eta_min(tiny_bop, tmp_path):
    """2 epochs of 2 steps: after epoch 1 the rate is the cosine at progress 1/2, at the end eta_min."""
    from hvnet.apps.train import train_from_config

    cfg = compose_train(
        [
            "debug=smoke",
            f"data.root={tiny_bop}",
            f"out_dir={tmp_path}",
            "trainer.progress=false",
            "logger.enabled=false",
            "trainer.epochs=2",
            "sched=budget_cosine",
            "sched.eta_min=1e-6",
        ]
    )
    s = train_from_config(cfg)
    assert s["steps"] == 4
    from hvnet.checkpoint import load_checkpoint

    hist = load_checkpoint(tmp_path / "checkpoints/last.pt")["metrics"]["history"]
    base = float(cfg.optim.lr)
    assert hist[0]["lr"] == pytest.approx(1e-6 + (base - 1e-6) * 0.5, rel=1e-9)
    assert hist[1]["lr"] == pytest.approx(1e-6, rel=1e-9)
