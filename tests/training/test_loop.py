import math
import subprocess
import sys

import pytest
import torch
from torch import nn

from swiftdiff.presets import TrainSettings
from swiftdiff.training.loop import Callback, DivergedError, EagerAdamW, TrainingRun, warmup_cosine

SETTINGS = TrainSettings(epochs=4, lr=0.1, batch_size=8, windows_per_epoch=32)


def regression(run: TrainingRun) -> torch.Tensor:
    x = torch.randn(8, 3, generator=run.torch_rng)
    target = x @ torch.tensor([[1.0], [-2.0], [0.5]])
    return nn.functional.mse_loss(run.model(x), target)


def new_run(**kwargs) -> TrainingRun:
    torch.manual_seed(0)
    return TrainingRun(nn.Linear(3, 1), SETTINGS, regression, seed=1, **kwargs)


class Recorder(Callback):
    def __init__(self):
        self.epoch_losses = []

    def on_epoch_end(self, run):
        self.epoch_losses.append(run.state.epoch_loss)


def test_training_lowers_the_loss():
    recorder = Recorder()
    run = new_run(callbacks=[recorder])
    state = run.fit()
    assert state.epoch == 4 and state.step == 16
    assert recorder.epoch_losses[-1] < 0.5 * recorder.epoch_losses[0]


def test_warmup_then_cosine():
    factor = warmup_cosine(total_steps=100, warmup_steps=10)
    assert factor(0) == pytest.approx(0.1) and factor(9) == pytest.approx(1.0)
    assert factor(10) == pytest.approx(1.0) and factor(55) == pytest.approx(0.5) and factor(100) == pytest.approx(0.0)


def test_resuming_gives_the_same_weights_as_running_through():
    straight = new_run()
    straight.fit()

    class StopAfterTwo(Callback):
        def on_epoch_end(self, run):
            if run.state.epoch == 2:
                raise KeyboardInterrupt

    interrupted = new_run(callbacks=[StopAfterTwo()])
    with pytest.raises(KeyboardInterrupt):
        interrupted.fit()
    saved = interrupted.state_dict()
    resumed = new_run()
    resumed.load_state_dict(saved)
    resumed.fit()
    for a, b in zip(straight.model.parameters(), resumed.model.parameters(), strict=True):
        assert torch.equal(a, b)


def test_nan_loss_stops_with_a_clear_error():
    def explode(run):
        return run.model(torch.ones(1, 3)).sum() * math.nan

    run = TrainingRun(nn.Linear(3, 1), SETTINGS, explode, seed=0)
    with pytest.raises(DivergedError, match=r"loss became nan at epoch 1, step 1"):
        run.fit()


def test_ema_follows_the_weights():
    run = new_run(ema_decay=0.5)
    run.fit()
    assert not torch.equal(run.final_model.weight, run.model.weight)
    assert torch.allclose(run.final_model.weight, run.model.weight, atol=0.1)


def _scripted(losses):
    """A run whose epoch means are `losses` (one step an epoch), the model kept trainable."""

    def loss(run):
        return run.model(torch.zeros(1, 3)).sum() * 0 + losses[run.state.epoch]

    settings = TrainSettings(epochs=len(losses), lr=4e-2, batch_size=8, windows_per_epoch=8)
    return TrainingRun(nn.Linear(3, 1), settings, loss, seed=0)


def test_a_loss_that_ends_far_above_its_best_is_divergence():
    run = _scripted([1.0, 0.61, 0.7, 5.0, 717.0, 900.0])
    with pytest.raises(DivergedError) as caught:
        run.fit()
    assert str(caught.value) == (
        "training diverged at epoch 6: loss 900 against 0.61 at epoch 2; try a lower learning rate than 0.04"
    )


def test_a_spike_that_recovers_is_not_divergence():
    state = _scripted([1.0, 0.5, 8.0, 40.0, 0.6, 4.0, 4.9, 4.5]).fit()  # 80x for two epochs, ending under 10x
    assert state.epoch == 8 and state.best_loss == 0.5 and state.best_epoch == 2


def test_gradients_are_clipped_to_the_global_norm():
    def steep(run):
        return 1000.0 * run.model(torch.ones(4, 3)).sum()  # gradient norm about 6,900

    for clip, bound in ((None, 1e3), (0.5, 0.5)):
        settings = TrainSettings(epochs=1, lr=1e-3, batch_size=8, windows_per_epoch=8, grad_clip=clip)
        run = TrainingRun(nn.Linear(3, 1), settings, steep, seed=0)
        run.fit()
        norm = torch.linalg.vector_norm(torch.cat([p.grad.flatten() for p in run.model.parameters()]))
        assert (norm <= bound + 1e-6) == (clip is not None), (clip, norm)


def test_settings_without_clipping_keep_their_recorded_form():
    # the cache keys hold TrainSettings.recorded(): a field added at its 'off' default changes no key
    assert "grad_clip" not in SETTINGS.recorded() and SETTINGS.recorded()["lr"] == 0.1
    assert TrainSettings(epochs=1, lr=0.1, grad_clip=1.0).recorded()["grad_clip"] == 1.0


def test_the_optimizer_updates_and_saves_as_torchs_adamw():
    """Weight decay, a schedule and a state saved in the middle and loaded into the other class:
    the weights equal torch.optim.AdamW's exactly, step after step."""
    weights = {}
    for optimizer_class in (EagerAdamW, torch.optim.AdamW):
        torch.manual_seed(0)
        model = nn.Sequential(nn.Linear(3, 5), nn.GELU(), nn.Linear(5, 1))
        start = [parameter.detach().clone() for parameter in model.parameters()]
        optimizer = optimizer_class(model.parameters(), lr=0.05, weight_decay=0.1)
        schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, warmup_cosine(12, 3))
        generator = torch.Generator().manual_seed(1)
        for step in range(12):
            if step == 6:  # on through the other class, from the state this one saved
                other = torch.optim.AdamW if optimizer_class is EagerAdamW else EagerAdamW
                saved = optimizer.state_dict()
                optimizer = other(model.parameters(), lr=0.05, weight_decay=0.1)
                optimizer.load_state_dict(saved)
                schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, warmup_cosine(12, 3), last_epoch=step - 1)
            x = torch.randn(8, 3, generator=generator)
            optimizer.zero_grad(set_to_none=True)
            model(x).pow(2).mean().backward()
            optimizer.step()
            schedule.step()
        weights[optimizer_class] = [parameter.detach().clone() for parameter in model.parameters()]
    assert all(torch.equal(ours, torch_s) for ours, torch_s in zip(*weights.values(), strict=True))
    assert not any(torch.equal(trained, first) for trained, first in zip(weights[EagerAdamW], start, strict=True))


def test_training_leaves_torch_dynamo_unimported():
    """What EagerAdamW is for: a process that trains never pays for importing TorchDynamo."""
    program = (
        "import sys, torch\n"
        "from torch import nn\n"
        "from swiftdiff.presets import TrainSettings\n"
        "from swiftdiff.training.loop import TrainingRun\n"
        "settings = TrainSettings(epochs=2, lr=0.1, batch_size=4, windows_per_epoch=8, grad_clip=1.0)\n"
        "run = TrainingRun(nn.Linear(3, 1), settings, lambda run: run.model(torch.randn(4, 3)).pow(2).mean(), seed=0)\n"
        "run.fit()\n"
        "run.state_dict()\n"
        "print('torch._dynamo' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"
