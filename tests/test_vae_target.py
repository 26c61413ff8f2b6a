"""The decoder's target (VAEConfig.decoder_target): the residual c_t - c_t-1 (the paper's) or the level c_t. What a
relabelled tuple imagines from a c its test dynamics never visit is where the two differ."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from cogol_ros.learn.vae import ContextVAE, VAEConfig, VAETrainer, soft_clamp

torch.set_num_threads(1)


def _zero_decoder(target: str) -> ContextVAE:
    vae = ContextVAE(VAEConfig(situation_dim=1, decoder_target=target), seed=0)
    with torch.no_grad():
        vae.decoder[-1].weight.zero_()
        vae.decoder[-1].bias.zero_()  # normalised mean 0, log-variance 0
        vae.c_mean.fill_(10.0), vae.c_std.fill_(2.0), vae.delta_mean.fill_(0.5), vae.delta_std.fill_(0.25)
        vae.normalizer_fitted.fill_(True)
    return vae


def test_the_target_frame_of_decode_and_of_the_mixture_view():
    c = torch.tensor([[3.0], [30.0]])
    z = torch.zeros(2, 2)
    mean, logvar = _zero_decoder("residual").decode(c, z)
    torch.testing.assert_close(mean, c + 0.5)
    raw = float(soft_clamp(torch.zeros(()), -8.0, 2.0))  # the decoder's log-variance for a raw output of 0
    torch.testing.assert_close(logvar, torch.full((2, 1), raw + 2 * np.log(0.25), dtype=torch.float32))
    level = _zero_decoder("level")
    mean, logvar = level.decode(c, z)
    torch.testing.assert_close(mean, torch.full((2, 1), 10.0))  # c_mean, whatever c_t-1 was
    torch.testing.assert_close(logvar, torch.full((2, 1), raw + 2 * np.log(2.0), dtype=torch.float32))
    log_w, comp_mean, _ = level.decode_mixture(c, z)
    assert log_w.shape == (2, 1) and torch.allclose(comp_mean[:, 0], mean)
    with pytest.raises(ValueError, match="decoder_target"):
        VAEConfig(situation_dim=1, decoder_target="step")


def _reverting(levels: np.ndarray, num: int, length: int, rng: np.random.Generator) -> np.ndarray:
    """c_t+1 = level + 0.1 (c_t - level) + noise: a process that returns at once to the level z sets."""
    z = np.repeat(levels, num)
    c = np.empty((len(z), length))
    c[:, 0] = z + rng.standard_normal(len(z))
    for t in range(1, length):
        c[:, t] = z + 0.1 * (c[:, t - 1] - z) + 0.5 * rng.standard_normal(len(z))
    return c[..., None]


def test_neither_target_imagines_the_test_dynamics_from_a_training_level():
    """Trained on levels 5 and 20, each seen only near its own level, then asked for the level-5 dynamics from
    c = 20 (a training c under a test belief, as relabelling asks; the process itself would go to about 6.5):
    from its own level each decoder is right, but from the other level both carry c's level into the imagined
    next value, the level decoder too, since c_t-1 tells the level as well as z does wherever it has data.
    (What docs/results/lost-sales.md section 7 reports for inventory: relabelling imagines the training level.)"""
    rng = np.random.default_rng(0)
    seqs = _reverting(np.array([5.0, 20.0]), 64, 30, rng)
    for target in ("residual", "level"):
        vae = ContextVAE(VAEConfig(situation_dim=1, hidden=16, kl_weight=0.1, decoder_target=target), seed=0)
        VAETrainer(vae).update(seqs, 800, np.random.default_rng(1))
        with torch.no_grad():
            z5 = vae.beliefs(torch.tensor(seqs[:64], dtype=torch.float32))[0][:, -1].mean(0, keepdim=True)
            own = float(vae.decode(torch.tensor([[5.0]]), z5)[0])
            imagined = float(vae.decode(torch.tensor([[20.0]]), z5)[0])
        assert own == pytest.approx(5.0, abs=1.0), target
        assert imagined > 12.0, (target, imagined)


def test_a_decoder_that_does_not_see_c_imagines_the_beliefs_step_from_any_c():
    """Random walks drifting by -1 or +1 a step, each seen only where its drift takes it (below or above the start):
    a decoder that does not read c_t-1 (VAEConfig.decoder_channels ()) can take the step from the belief
    only, so under the +1 walks' belief it imagines +1 from a c that only the -1 walks reach, as relabelling asks."""
    rng = np.random.default_rng(0)
    drift = np.repeat([-1.0, 1.0], 64)
    c = np.cumsum(drift[:, None] + 0.2 * rng.standard_normal((128, 30)), axis=1)[..., None]
    vae = ContextVAE(VAEConfig(situation_dim=1, hidden=16, kl_weight=0.1, decoder_channels=()), seed=0)
    VAETrainer(vae).update(c, 800, np.random.default_rng(1))
    with torch.no_grad():
        z_up = vae.beliefs(torch.tensor(c[64:], dtype=torch.float32))[0][:, -1].mean(0, keepdim=True)
        far_below, far_above = (float(vae.decode(torch.tensor([[x]]), z_up)[0]) - x for x in (-25.0, 25.0))
    assert far_below == pytest.approx(1.0, abs=0.2) and far_below == pytest.approx(far_above, abs=1e-5)
    seeing = ContextVAE(VAEConfig(situation_dim=1, hidden=16), seed=0)
    blind = ContextVAE(VAEConfig(situation_dim=1, hidden=16, decoder_channels=()), seed=0)
    z = torch.zeros(2, 2)
    a, b = (vae_.decode(torch.tensor([[-3.0], [4.0]]), z)[0] - torch.tensor([[-3.0], [4.0]]) for vae_ in (seeing, blind))
    assert not torch.allclose(a[0], a[1]) and torch.allclose(b[0], b[1])  # the same weights: only the input differs
    assert VAEConfig(situation_dim=3, decoder_channels=[2, 0]).decoder_mask().tolist() == [1.0, 0.0, 1.0]
    for bad in ((3,), (0, 0)):
        with pytest.raises(ValueError, match="decoder_channels"):
            VAEConfig(situation_dim=3, decoder_channels=bad)


def test_level_unread_decodes_the_level_where_it_does_not_read_and_the_step_where_it_does():
    """"level_unread": the frame of each channel is the level's where the decoder does not read c_t-1 and the
    residual's where it does; trained on a level set by z beside a clock (+1 a step), it imagines the clock's step
    exactly (far below a level decoder's least variance) and z's level from a c of the other level."""
    c = torch.tensor([[3.0, 7.0], [30.0, -2.0]])
    cfg = VAEConfig(situation_dim=2, decoder_target="level_unread", decoder_channels=(1,))
    assert cfg.level_mask().tolist() == [1.0, 0.0]
    vae = ContextVAE(cfg, seed=0)
    with torch.no_grad():
        vae.decoder[-1].weight.zero_()
        vae.decoder[-1].bias.zero_()
        vae.c_mean.fill_(10.0), vae.c_std.fill_(2.0), vae.delta_mean.fill_(0.5), vae.delta_std.fill_(0.25)
        vae.normalizer_fitted.fill_(True)
        mean, logvar = vae.decode(c, torch.zeros(2, 2))
    torch.testing.assert_close(mean, torch.tensor([[10.0, 7.5], [10.0, -1.5]]))
    raw = float(soft_clamp(torch.zeros(()), -8.0, 2.0))
    torch.testing.assert_close(logvar[0], torch.tensor([raw + 2 * np.log(2.0), raw + 2 * np.log(0.25)],
                                                       dtype=torch.float32))
    with pytest.raises(ValueError, match="level_unread"):
        VAEConfig(situation_dim=2, decoder_target="level_unread")

    rng = np.random.default_rng(0)
    level = np.repeat([5.0, 20.0], 64)
    demand = level[:, None] + 0.5 * rng.standard_normal((128, 30))
    clock = np.broadcast_to(np.arange(30.0), (128, 30)) + rng.integers(0, 50, size=(128, 1))
    seqs = np.stack([demand, clock], axis=-1)
    vae = ContextVAE(VAEConfig(situation_dim=2, hidden=16, kl_weight=0.1, decoder_target="level_unread",
                               decoder_channels=(1,)), seed=0)
    VAETrainer(vae).update(seqs, 800, np.random.default_rng(1))
    with torch.no_grad():
        z5 = vae.beliefs(torch.tensor(seqs[:64], dtype=torch.float32))[0][:, -1].mean(0, keepdim=True)
        mean, logvar = vae.decode(torch.tensor([[20.0, 40.0]]), z5)
    assert float(mean[0, 0]) == pytest.approx(5.0, abs=1.0)          # z's level, not c's
    assert float(mean[0, 1]) == pytest.approx(41.0, abs=0.05)        # the clock's step
    assert float(torch.exp(0.5 * logvar[0, 1])) < 0.05
