import torch

from m2da.train import build_optimizer, build_scheduler, example_targets, train_step


def _loss(model, inputs, targets, seed):
    from m2da.losses import m2da_loss
    torch.manual_seed(seed)
    model.train()
    with torch.no_grad():
        return float(m2da_loss(model(inputs), targets, model.cfg.loss)["total"])


def test_one_step_lowers_the_loss(tiny_model):
    inputs, targets = tiny_model.example_inputs(2), example_targets(tiny_model, 2)
    optimizer = build_optimizer(tiny_model, tiny_model.cfg.optim)
    before = _loss(tiny_model, inputs, targets, seed=1)
    torch.manual_seed(1)  # same dropout and token masks as the measurements
    terms = train_step(tiny_model, inputs, targets, optimizer, grad_clip=10.0)
    after = _loss(tiny_model, inputs, targets, seed=1)
    assert terms["total"] == before
    assert after < before


def test_two_learning_rates_and_cosine_schedule(tiny_model):
    cfg = tiny_model.cfg.optim
    optimizer = build_optimizer(tiny_model, cfg)
    lrs = {g["name"]: g["lr"] for g in optimizer.param_groups}
    assert lrs == {"transformer": 5e-4, "backbone": 2e-4}
    n_backbone = sum(p.numel() for p in optimizer.param_groups[1]["params"])
    assert n_backbone == sum(p.numel() for m in (tiny_model.camera_encoder, tiny_model.lidar_encoder,
                                                  tiny_model.attention.encoder) for p in m.parameters())
    scheduler = build_scheduler(optimizer, cfg.__class__(epochs=4, warmup_epochs=1), steps_per_epoch=10)
    seen = []
    for _ in range(40):
        seen.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert seen[0] < seen[9] == 5e-4 and seen[10] == 5e-4
    assert seen[25] < seen[15] and seen[-1] < 2e-5
