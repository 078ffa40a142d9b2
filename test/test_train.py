import pytest

torch = pytest.importorskip("torch")

from dels3d_ros.core.training.loop import TrainConfig, train  # noqa: E402

W_TRUE = torch.tensor([[1.0], [-2.0], [0.5], [3.0]])


def batch_at(step):
    g = torch.Generator().manual_seed(step)
    x = torch.randn(16, 4, generator=g)
    return x, x @ W_TRUE + 0.01 * torch.randn(16, 1, generator=g)


def mse(model, batch):
    x, y = batch
    return torch.nn.functional.mse_loss(model(x), y)


VAL = batch_at(10**6)


def fresh_model():
    torch.manual_seed(7)
    return torch.nn.Linear(4, 1)


def test_a_resumed_run_ends_exactly_where_an_uninterrupted_one_does(tmp_path):
    whole, _ = train(fresh_model(), batch_at, mse, lambda m: mse(m, VAL).item(),
                     TrainConfig(steps=60, lr=0.1, validate_every=10), tmp_path / "a.pt", show_progress=False)
    model_a = fresh_model()
    train(model_a, batch_at, mse, lambda m: mse(m, VAL).item(), TrainConfig(steps=60, lr=0.1, validate_every=10),
          tmp_path / "a2.pt", show_progress=False)
    def stopped_at_35(step):
        if step == 35:
            raise KeyboardInterrupt          # the session ends mid-run, after the checkpoint at step 30
        return batch_at(step)
    with pytest.raises(KeyboardInterrupt):
        train(fresh_model(), stopped_at_35, mse, lambda m: mse(m, VAL).item(),
              TrainConfig(steps=60, lr=0.1, validate_every=10), tmp_path / "b.pt", show_progress=False)
    resumed = fresh_model()                                       # a new process: weights come from the file
    result, best = train(resumed, batch_at, mse, lambda m: mse(m, VAL).item(),
                         TrainConfig(steps=60, lr=0.1, validate_every=10), tmp_path / "b.pt", show_progress=False)
    assert result.step == 60 and [h[0] for h in result.history] == [10, 20, 30, 40, 50, 60]
    assert (result.resumed_at, result.steps_this_run, whole.steps_this_run) == (30, 30, 60), "what the sidecar says"
    assert torch.equal(resumed.weight, model_a.weight) and torch.equal(resumed.bias, model_a.bias)
    assert result.history == whole.history
    assert mse(resumed, VAL).item() < 0.1 * mse(fresh_model(), VAL).item()       # it learned


def test_the_best_weights_by_validation_are_kept(tmp_path):
    scores = iter([5.0, 3.0, 4.0, 6.0])
    model = fresh_model()
    constant = {"lr": 0.1, "final_lr_fraction": 1.0, "validate_every": 10}
    result, best = train(model, batch_at, mse, lambda m: next(scores), TrainConfig(steps=40, **constant),
                         tmp_path / "c.pt", show_progress=False)
    at_20 = fresh_model()
    train(at_20, batch_at, mse, lambda m: 0.0, TrainConfig(steps=20, **constant),
          tmp_path / "d.pt", show_progress=False)
    assert result.best_step == 20 and result.best_validation == 3.0
    assert torch.equal(best["weight"], at_20.weight) and not torch.equal(best["weight"], model.weight)
    assert not (tmp_path / "c.pt.partial").exists()
    with pytest.raises(ValueError, match="steps"):
        TrainConfig(steps=0)


def test_the_learning_rate_decays_from_lr_to_its_final_fraction():
    config = TrainConfig(steps=100, lr=1e-3, final_lr_fraction=0.1)
    lrs = [config.lr_at(s) for s in range(101)]
    assert lrs[0] == pytest.approx(1e-3) and lrs[100] == pytest.approx(1e-4)
    assert all(a >= b for a, b in zip(lrs, lrs[1:], strict=False))
