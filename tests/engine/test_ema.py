"""trainer.ema_decay: the weight average's arithmetic, that validation / best.pt / last.pt carry it while the
trained weights travel beside it, and that a resume continues both exactly."""

from __future__ import annotations

import pytest
import torch
from conftest import compose_train

from hvnet.apps.train import settings_from_config, train_from_config
from hvnet.checkpoint import load_checkpoint
from hvnet.engine.ema import WeightEma, check_ema_decay, ema_decay_at


def test_the_average_moves_by_the_ramped_decay_and_copies_integer_buffers():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.BatchNorm1d(2))
    ema = WeightEma(net, 0.9)
    before = {k: v.clone() for k, v in ema.module.state_dict().items()}
    with torch.no_grad():
        for p in net.parameters():
            p.add_(1.0)
    net.train()
    net(torch.randn(4, 3))  # moves BatchNorm's running statistics and its batch count
    ema.update(net)
    d0 = (1.0 + 0) / (10.0 + 0)  # the ramp: 0.1 at the first update, below the 0.9 asked for
    assert ema_decay_at(0.9, 0) == pytest.approx(d0) and ema_decay_at(0.9, 10**6) == 0.9
    now = net.state_dict()
    for k, v in ema.module.state_dict().items():
        if v.dtype.is_floating_point:
            torch.testing.assert_close(v, d0 * before[k] + (1 - d0) * now[k])
        else:
            assert torch.equal(v, now[k]), k  # num_batches_tracked copied
    assert not any(p.requires_grad for p in ema.module.parameters()) and ema.updates == 1
    assert ema.state() == {"decay": 0.9, "updates": 1}


@pytest.mark.parametrize("bad", [0, 1, 1.5, -0.1, True, "x", float("nan")])
def test_bad_decays_are_refused_naming_the_key(bad, tmp_path):
    with pytest.raises(ValueError, match=r"trainer\.ema_decay: expected a number in \(0, 1\)"):
        check_ema_decay(bad)
    value = {True: "true", "x": "x"}.get(bad, str(bad)) if not isinstance(bad, float) or bad == bad else "nan"
    with pytest.raises(ValueError, match=r"trainer\.ema_decay: expected"):  # before any data is read
        settings_from_config(compose_train(["debug=smoke", f"out_dir={tmp_path}", f"trainer.ema_decay={value}"]))


def _cfg(root, out, *extra):
    return compose_train(
        ["debug=smoke", f"data.root={root}", f"out_dir={out}", "trainer.progress=false", "logger.enabled=false", *extra]
    )


@pytest.mark.slow
def test_checkpoints_carry_the_average_and_a_resume_continues_it_exactly(tiny_bop, tmp_path):
    full = train_from_config(_cfg(tiny_bop, tmp_path / "a", "trainer.epochs=2", "trainer.ema_decay=0.5"))
    assert full["steps"] == 4
    c = load_checkpoint(tmp_path / "a/checkpoints/last.pt")
    assert c["ema"] == {"decay": 0.5, "updates": 4}
    avg, trained = c["state_dict"], c["train_state_dict"]
    assert avg.keys() == trained.keys()
    assert any(not torch.equal(avg[k], trained[k]) for k in avg if avg[k].dtype.is_floating_point)
    # the same run without the average ends at the trained weights exactly (the average changes no step)
    plain = train_from_config(_cfg(tiny_bop, tmp_path / "p", "trainer.epochs=2"))
    assert plain["steps"] == 4
    p = load_checkpoint(tmp_path / "p/checkpoints/last.pt")
    assert "train_state_dict" not in p and "ema" not in p
    for k in trained:
        assert torch.equal(trained[k], p["state_dict"][k]), k
    # 2 epochs == 1 epoch + resume + 1 epoch: both the trained weights and the average
    train_from_config(_cfg(tiny_bop, tmp_path / "b", "trainer.epochs=1", "trainer.ema_decay=0.5"))
    again = ("trainer.epochs=2", "trainer.ema_decay=0.5", "trainer.resume=true")
    train_from_config(_cfg(tiny_bop, tmp_path / "b", *again))
    b = load_checkpoint(tmp_path / "b/checkpoints/last.pt")
    assert b["ema"] == {"decay": 0.5, "updates": 4}
    for k in avg:
        assert torch.equal(avg[k], b["state_dict"][k]), k
        assert torch.equal(trained[k], b["train_state_dict"][k]), k
