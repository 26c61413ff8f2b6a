"""The VAEs of several seeds trained as one model (`VAETrainer` with S VAEs, cogol_ros.learn.seed_gru): each seed is
still the VAE a trainer of that VAE alone (S = 1) trains, within float rounding."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from cogol_ros.learn.seed_gru import gru_at_steps
from cogol_ros.learn.vae import ContextVAE, VAEConfig, VAETrainer, loss_draws, seed_loss

GRU_NAMES = ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0")


def test_gru_at_steps_is_nn_gru_read_at_each_rows_step():
    """Outputs and weight gradients equal nn.GRU's run to the end and read at each row's step, for
    several seeds whose rows end at different steps (ties, the first and the last step included)."""
    torch.manual_seed(0)
    s, b, length, inp, hid = 3, 7, 9, 4, 5
    grus = [nn.GRU(inp, hid, batch_first=True) for _ in range(s)]
    x = torch.randn(s, b, length, inp)
    steps = torch.tensor([[0, 8, 3, 3, 5, 1, 8], [2, 2, 2, 2, 2, 2, 2], [8, 0, 6, 7, 4, 4, 0]])
    w = torch.randn(s, b, hid)
    ref = []
    for i, g in enumerate(grus):
        out = g(x[i])[0][torch.arange(b), steps[i]]
        (out * w[i]).sum().backward()
        ref.append(out.detach())
    ws = [torch.stack([getattr(g, n) for g in grus]).detach().clone().requires_grad_() for n in GRU_NAMES]
    mine = gru_at_steps(x, steps, *ws)
    (mine * w).sum().backward()
    torch.testing.assert_close(mine.detach(), torch.stack(ref), rtol=1e-5, atol=1e-6)
    for n, p in zip(GRU_NAMES, ws):
        torch.testing.assert_close(p.grad, torch.stack([getattr(g, n).grad for g in grus]), rtol=1e-5, atol=1e-6,
                                   msg=n)


def test_gru_at_steps_rejects_steps_outside_the_sequence():
    x = torch.zeros(1, 2, 4, 3)
    ws = [torch.zeros(1, 6, 3), torch.zeros(1, 6, 2), torch.zeros(1, 6), torch.zeros(1, 6)]
    for bad in (torch.tensor([[0, 4]]), torch.tensor([[-1, 0]]), torch.tensor([[0, 1, 2]])):
        with pytest.raises(ValueError, match="steps"):
            gru_at_steps(x, bad, *ws)


def _pools(n=3, m=24, length=16, dc=2, shift=0):
    return [np.random.default_rng(s + shift).normal(size=(m, length, dc)).cumsum(1) for s in range(n)]


def _vaes(cfg, pools):
    out = [ContextVAE(cfg, seed=s) for s in range(len(pools))]
    for m, p in zip(out, pools):
        m.fit_normalizer(p)
    return out


@pytest.mark.parametrize("decoder,channels", [("gaussian", None), ("mixture", None), ("mixture", (1,)), ("gaussian", ())])
def test_seed_loss_of_stacked_vaes_is_each_vaes_loss(decoder, channels):
    cfg = VAEConfig(situation_dim=2, decoder=decoder, free_bits=0.1, decoder_channels=channels)
    pools = _pools()
    models = _vaes(cfg, pools)
    c = torch.tensor(np.stack([p[:8] for p in pools]), dtype=torch.float32)
    solo, draws = [], []
    for i, m in enumerate(models):
        solo.append(m.loss(c[i], np.random.default_rng(i))[0])
        draws.append(loss_draws(8, c.shape[2], cfg.latent_dim, np.random.default_rng(i), c))
    params = [torch.stack(ps) for ps in zip(*(list(m.parameters()) for m in models))]
    norm = [torch.stack(b) for b in zip(*(m.normalizer() for m in models))]
    total, nll, kl = seed_loss(cfg, params, norm, c, *(torch.stack(d) for d in zip(*draws)))
    torch.testing.assert_close(total, torch.stack(solo).detach(), rtol=1e-5, atol=1e-6)
    assert total.shape == nll.shape == kl.shape == (3,)


@pytest.mark.parametrize("decoder,window", [("gaussian", None), ("mixture", 6)])
def test_seeds_trained_together_equal_each_seed_trained_alone(decoder, window):
    """20 updates of 3 seeds' VAEs as one trainer: each seed's weights, Adam moments and stats equal those of
    a trainer of that VAE alone (same pool, same generator) within rtol 1e-5 / atol 1e-6."""
    cfg = VAEConfig(situation_dim=2, decoder=decoder, window=window, batch_size=16)
    pools = _pools()
    solo = [VAETrainer(m) for m in _vaes(cfg, pools)]
    stats_solo = [t.update(p, 20, np.random.default_rng(10 + i)) for i, (t, p) in enumerate(zip(solo, pools))]
    together = VAETrainer(_vaes(cfg, pools))
    stats = together.update_seeds(pools, 20, [np.random.default_rng(10 + i) for i in range(3)])
    for a, db, sa, sb in zip(solo, together.state_dicts(), stats_solo, stats):
        (da,) = a.state_dicts()
        assert da.keys() == db.keys() and int(db["num_updates"]) == 20
        for k in da:
            torch.testing.assert_close(db[k].float(), da[k].float(), rtol=1e-5, atol=1e-6, msg=k)
        assert sb == pytest.approx(sa, rel=1e-5, abs=1e-6)
    # the models are the record: each holds its seed's trained weights
    for a, m in zip(solo, together.models):
        for k, v in a.models[0].state_dict().items():
            torch.testing.assert_close(m.state_dict()[k].float(), v.float(), rtol=1e-5, atol=1e-6, msg=k)


def test_a_seeds_data_moves_only_its_own_vae():
    cfg = VAEConfig(situation_dim=2, batch_size=8)
    results = []
    for pools in (_pools(), _pools()[:1] + _pools(shift=5)[1:2] + _pools()[2:]):
        trainer = VAETrainer(_vaes(cfg, _pools()))  # same initial normaliser for both
        trainer.update_seeds(pools, 5, [np.random.default_rng(i) for i in range(3)])
        results.append([m.state_dict() for m in trainer.models])
    for s in (0, 2):
        for k, v in results[0][s].items():
            assert torch.equal(v, results[1][s][k]), (s, k)
    assert not torch.equal(results[0][1]["head.weight"], results[1][1]["head.weight"])


def test_a_resumed_trainer_continues_as_the_uninterrupted_one():
    """What a checkpoint keeps (each seed's state dict, and its generator) is all the trainer needs: rebuilt
    from it, it continues bit for bit, whether the seeds resume together or one by one."""
    import copy

    cfg = VAEConfig(situation_dim=2, batch_size=8)
    pools = _pools()
    whole = VAETrainer(_vaes(cfg, pools))
    rngs = [np.random.default_rng(i) for i in range(3)]
    whole.update_seeds(pools, 6, rngs)
    states, saved_rngs = whole.state_dicts(), copy.deepcopy(rngs)
    whole.update_seeds(pools, 6, rngs)
    resumed = VAETrainer([ContextVAE(cfg, seed=9) for _ in pools])
    resumed.load_state_dicts(states)
    resumed.update_seeds(pools, 6, copy.deepcopy(saved_rngs))
    for a, b in zip(whole.models, resumed.models):
        for k, v in a.state_dict().items():
            assert torch.equal(v, b.state_dict()[k]), k
    alone = VAETrainer(ContextVAE(cfg, seed=9))
    alone.load_state_dicts(states[1:2])
    alone.update(pools[1], 6, copy.deepcopy(saved_rngs[1]))
    for k, v in whole.models[1].state_dict().items():
        torch.testing.assert_close(alone.models[0].state_dict()[k].float(), v.float(), rtol=1e-5, atol=1e-6, msg=k)


def test_bad_input_is_rejected():
    cfg = VAEConfig(situation_dim=2)
    models = _vaes(cfg, _pools(2))
    with pytest.raises(ValueError, match="share their config"):
        VAETrainer([models[0], ContextVAE(VAEConfig(situation_dim=2, hidden=8))])
    trainer = VAETrainer(models)
    with pytest.raises(ValueError, match="one pool"):
        trainer.update_seeds(_pools(1), 1, [np.random.default_rng(0)])
    with pytest.raises(ValueError, match="update_seeds"):
        trainer.update(_pools(1)[0], 1, np.random.default_rng(0))
    bad = _pools(2)
    bad[1][0, 3, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        trainer.update_seeds(bad, 1, [np.random.default_rng(0), np.random.default_rng(1)])
    with pytest.raises(ValueError, match="VAETrainer: needs"):
        VAETrainer([])
    states = trainer.state_dicts()
    states[1] = dict(states[1], num_updates=torch.tensor(3))
    with pytest.raises(ValueError, match="different updates"):
        trainer.load_state_dicts(states)


@pytest.mark.parametrize("decoder", ["gaussian", "mixture"])
def test_several_reconstruction_steps_average_the_one_step_nll_under_one_z(decoder):
    """`VAEConfig.reconstruction_steps` K: eq. 2's NLL is the mean of the K one-step NLLs, each decoded with the
    same z (the belief step t and its noise are shared), the KL is unchanged; K draws K taus per sequence."""
    cfg1 = VAEConfig(situation_dim=2, decoder=decoder)
    cfg4 = VAEConfig(situation_dim=2, decoder=decoder, reconstruction_steps=4)
    pools = _pools(n=2)
    models = _vaes(cfg4, pools)
    c = torch.tensor(np.stack([p[:8] for p in pools]), dtype=torch.float32)
    draws = [loss_draws(8, c.shape[2], cfg4.latent_dim, np.random.default_rng(i), c, steps=4) for i in range(2)]
    t, tau, eps = (torch.stack(d) for d in zip(*draws))
    assert tau.shape == (2, 8, 4) and int(tau.min()) >= 1 and int(tau.max()) < c.shape[2]
    params = [torch.stack(ps) for ps in zip(*(list(m.parameters()) for m in models))]
    norm = [torch.stack(b) for b in zip(*(m.normalizer() for m in models))]
    total, nll, kl = seed_loss(cfg4, params, norm, c, t, tau, eps)
    one = [seed_loss(cfg1, params, norm, c, t, tau[:, :, k], eps) for k in range(4)]
    torch.testing.assert_close(nll, torch.stack([o[1] for o in one]).mean(0), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(kl, one[0][2], rtol=1e-6, atol=1e-7)
    assert not torch.allclose(one[0][1], one[1][1])  # the steps differ, so the average is not one step's
    # and a model's own loss reads its config's K
    solo = models[0].loss(c[0], np.random.default_rng(0))[0]
    torch.testing.assert_close(solo, total[0].detach(), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="reconstruction_steps"):
        VAEConfig(situation_dim=2, reconstruction_steps=0)
