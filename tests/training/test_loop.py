"""The resumable loop: a run interrupted after a checkpoint and resumed ends exactly where an uninterrupted
run ends; the learning-rate schedule."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from safetensors.torch import load_file
from torch import nn

from services.central_learner.training.loop import STATE_TENSORS, TrainLoop, lr_at
from services.central_learner.training.recipe import OptimConfig

CFG = OptimConfig(steps=6, batch_size=8, lr=1e-2, warmup=2, checkpoint_every=3)


class CrashError(RuntimeError):
    pass


def _model() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(4, 16), nn.BatchNorm1d(16), nn.ReLU(), nn.Linear(16, 1))


def _step(model: nn.Module, data: torch.Tensor, crash_at: int | None = None, calls: list[int] | None = None):
    def step(rng: np.random.Generator, generator: torch.Generator):
        if calls is not None:
            calls.append(1)
            if crash_at is not None and len(calls) == crash_at:
                raise CrashError
        idx = torch.from_numpy(rng.integers(len(data), size=8))
        noise = torch.randn(8, 1, generator=generator)
        loss = (model(data[idx]) - noise).square().mean()
        return loss, {"mse": float(loss.detach())}

    return step


def _loop(model: nn.Module, state: Path, cfg: OptimConfig = CFG) -> TrainLoop:
    return TrainLoop("t", {"m": model}, list(model.parameters()), cfg, state, seed=3, progress=False)


@pytest.mark.parametrize("ema", [0.0, 0.9])
def test_resume_reproduces_an_uninterrupted_run(tmp_path: Path, ema: float) -> None:
    cfg = CFG.model_copy(update={"ema": ema})
    data = torch.randn(64, 4)
    straight = _model()
    _loop(straight, tmp_path / "a", cfg).run(_step(straight, data))

    interrupted = _model()
    with pytest.raises(CrashError):
        _loop(interrupted, tmp_path / "b", cfg).run(_step(interrupted, data, crash_at=5, calls=[]))
    resumed = _model()  # a fresh process: new module, new loop, same directory
    result = _loop(resumed, tmp_path / "b", cfg).run(_step(resumed, data))
    assert result.resumed_from == 3
    for (name, a), (_, b) in zip(straight.state_dict().items(), resumed.state_dict().items(), strict=True):
        assert torch.equal(a, b), name
    assert [h["step"] for h in result.history] == [1, 2, 3, 4, 5, 6]
    # A finished loop does nothing when run again.
    again = _model()
    assert _loop(again, tmp_path / "a", cfg).run(_step(again, data, crash_at=1, calls=[])).resumed_from == 6
    for (name, a), (_, b) in zip(straight.state_dict().items(), again.state_dict().items(), strict=True):
        assert torch.equal(a, b), name


def _flat(params) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in params])


def test_ema_hands_back_the_warmed_up_moving_average(tmp_path: Path) -> None:
    decay = 0.5
    model = nn.Linear(3, 1)
    data = torch.randn(32, 3)
    seen: list[torch.Tensor] = []  # the weights each step starts from: after 0, 1, ... optimiser steps

    def step(rng: np.random.Generator, generator: torch.Generator):
        seen.append(_flat(model.parameters()))
        return model(data[torch.from_numpy(rng.integers(32, size=8))]).square().mean(), {}

    cfg = CFG.model_copy(update={"ema": decay, "steps": 8})
    TrainLoop("t", {"m": model}, list(model.parameters()), cfg, tmp_path, seed=1, progress=False).run(step)
    saved = load_file(str(tmp_path / STATE_TENSORS))
    raw = [*seen[1:], _flat([saved["module.m.weight"], saved["module.m.bias"]])]  # after steps 1..8
    expected = raw[0]
    for n, weights in enumerate(raw[1:], start=1):
        expected = torch.lerp(expected, weights, 1 - min(decay, (1 + n) / (10 + n)))
    handed_back = _flat(model.parameters())
    torch.testing.assert_close(handed_back, expected)
    assert not torch.allclose(handed_back, raw[-1])  # the modules hold the average, not the last step


def test_resume_refuses_another_optimiser_config(tmp_path: Path) -> None:
    model = _model()
    _loop(model, tmp_path).run(_step(model, torch.randn(16, 4)))
    other = TrainLoop(
        "t", {"m": model}, list(model.parameters()), CFG.model_copy(update={"lr": 1.0}), tmp_path, 3, False
    )
    with pytest.raises(ValueError, match="another optimiser config"):
        other.load()


@given(st.integers(0, 400), st.integers(1, 400), st.integers(0, 50))
def test_lr_schedule_stays_between_floor_and_peak(step: int, steps: int, warmup: int) -> None:
    cfg = OptimConfig(steps=steps, batch_size=1, lr=0.1, warmup=warmup, min_lr_ratio=0.1)
    lr = lr_at(step, cfg)
    assert 0 < lr <= 0.1 + 1e-12
    if step >= warmup:
        assert lr >= 0.01 - 1e-12
        assert lr_at(step + 1, cfg) <= lr + 1e-12  # cosine never rises again


def test_lr_warmup_is_linear() -> None:
    cfg = OptimConfig(steps=100, batch_size=1, lr=1.0, warmup=4)
    assert [lr_at(s, cfg) for s in range(4)] == [0.25, 0.5, 0.75, 1.0]
