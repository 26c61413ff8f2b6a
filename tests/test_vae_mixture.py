"""The mixture decoder of the context VAE and the decoder check.

Hand-checkable cases first (the NLL, the sampling frequencies, K = 1 against the Gaussian decoder), then
one small VAE per decoder trained on a jump process (the goal process of Cheetah-Goal: stay, or jump by
+1 with probability h) that the decoder check reads: the Gaussian decoder imagines backward jumps that
the process never makes, the mixture imagines the jump rate and sign of the truth.
"""
from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from lab.checks.decoder_check import decoder_check
from cogol_ros.envs.cheetah_goal import GoalJumpProcess
from cogol_ros.learn.vae import ContextVAE, VAEConfig, VAETrainer, gaussian_nll, mixture_moments, mixture_nll

torch.set_num_threads(1)


def _normal_pdf(x, mu, var):
    return math.exp(-0.5 * (x - mu) ** 2 / var) / math.sqrt(2 * math.pi * var)


# -- the likelihood -------------------------------------------------------------------------------

def test_mixture_nll_on_hand_numbers():
    """1-d: w = (0.25, 0.75), means (0, 2), variances (1, 4) at x = 1; 2-d: diagonal per component."""
    x = torch.tensor([[1.0]])
    log_w = torch.log(torch.tensor([[0.25, 0.75]]))
    mean = torch.tensor([[[0.0], [2.0]]])
    logvar = torch.log(torch.tensor([[[1.0], [4.0]]]))
    want = -math.log(0.25 * _normal_pdf(1, 0, 1) + 0.75 * _normal_pdf(1, 2, 4))
    assert float(mixture_nll(x, log_w, mean, logvar)) == pytest.approx(want, rel=1e-6)

    x2 = torch.tensor([[0.5, -1.0]])
    mean2 = torch.tensor([[[0.0, 0.0], [1.0, -1.0]]])
    logvar2 = torch.log(torch.tensor([[[1.0, 0.25], [2.0, 1.0]]]))
    p = (0.25 * _normal_pdf(0.5, 0, 1) * _normal_pdf(-1, 0, 0.25)
         + 0.75 * _normal_pdf(0.5, 1, 2) * _normal_pdf(-1, -1, 1))
    assert float(mixture_nll(x2, log_w, mean2, logvar2)) == pytest.approx(-math.log(p), rel=1e-6)


def test_mixture_moments_on_hand_numbers():
    """Mean 0.25*0 + 0.75*2 = 1.5; variance 0.25*(1 + 2.25) + 0.75*(4 + 0.25) = 4.0."""
    mean, logvar = mixture_moments(torch.log(torch.tensor([0.25, 0.75])), torch.tensor([[0.0], [2.0]]),
                                   torch.log(torch.tensor([[1.0], [4.0]])))
    assert float(mean) == pytest.approx(1.5) and float(logvar.exp()) == pytest.approx(4.0)


def test_one_component_nll_is_the_gaussian():
    g = torch.Generator().manual_seed(0)
    x, mean, logvar = torch.randn(5, 3, generator=g), torch.randn(5, 3, generator=g), torch.randn(5, 3, generator=g)
    torch.testing.assert_close(mixture_nll(x, torch.zeros(5, 1), mean[:, None], logvar[:, None]),
                               gaussian_nll(x, mean, logvar), rtol=0, atol=1e-6)


def _pair(dc: int = 2, seed: int = 0):
    """A Gaussian VAE and a K = 1 mixture VAE with the same encoder and the same decoder outputs."""
    gauss = ContextVAE(VAEConfig(situation_dim=dc, hidden=16), seed=seed)
    mix = ContextVAE(VAEConfig(situation_dim=dc, hidden=16, decoder="mixture", mixture_components=1), seed=seed + 1)
    seqs = np.cumsum(np.random.default_rng(seed).standard_normal((6, 12, dc)), axis=1) * 3.0 + 10.0
    gauss.fit_normalizer(seqs)
    state = gauss.state_dict()
    last = "decoder.4"
    with torch.no_grad():  # mixture's last layer: row 0 is the logit (any value), rows 1: are the Gaussian's
        w = torch.cat([torch.randn(1, 16), state[f"{last}.weight"]])
        b = torch.cat([torch.tensor([0.7]), state[f"{last}.bias"]])
    mix.load_state_dict({**state, f"{last}.weight": w, f"{last}.bias": b})
    return gauss, mix, seqs


def test_one_component_mixture_is_the_gaussian_decoder():
    """K = 1: same ELBO (same draws), same decode, a single component of weight 1, and the same samples."""
    gauss, mix, seqs = _pair()
    lg, sg = gauss.loss(seqs, torch.Generator().manual_seed(5))
    lm, sm = mix.loss(seqs, torch.Generator().manual_seed(5))
    assert float(lm.detach()) == pytest.approx(float(lg.detach()), abs=1e-5)
    assert sm["nll"] == pytest.approx(sg["nll"], abs=1e-5)
    c, z = torch.tensor(seqs[:, 3], dtype=torch.float32), torch.randn(6, 2, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        for a, b in zip(gauss.decode(c, z), mix.decode(c, z)):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-5)
        log_w, mean, logvar = mix.decode_mixture(c, z)
        assert log_w.shape == (6, 1) and float(log_w.abs().max()) < 1e-6
        torch.testing.assert_close(mean[:, 0], gauss.decode(c, z)[0], rtol=0, atol=1e-5)
        for gen in (lambda: torch.Generator().manual_seed(3), lambda: np.random.default_rng(3)):
            torch.testing.assert_close(mix.sample_next(c, z, gen()), gauss.sample_next(c, z, gen()), rtol=0, atol=1e-5)


def test_gaussian_decoder_keeps_its_parameters_and_shipped_checkpoints_load():
    from pathlib import Path

    import cogol_ros
    from cogol_ros.learn.policy import Policy

    model = ContextVAE(VAEConfig(situation_dim=2))
    assert model.decoder[-1].out_features == 4 and VAEConfig(situation_dim=2).decoder == "gaussian"
    mix = ContextVAE(VAEConfig(situation_dim=2, decoder="mixture", mixture_components=3))
    assert list(mix.state_dict()) == list(model.state_dict()) and mix.decoder[-1].out_features == 3 * 5
    vae = Policy.load(str(Path(cogol_ros.__file__).parent / "assets" / "tracking_cogol.safetensors")).vae
    assert vae.config.decoder == "gaussian" and vae.decoder[-1].out_features == 2 * vae.config.situation_dim


def test_mixture_checkpoint_round_trip(tmp_path):
    """The config (as a checkpoint header stores it) and the weights rebuild the same mixture."""
    model = ContextVAE(VAEConfig(situation_dim=2, hidden=16, decoder="mixture", mixture_components=4), seed=2)
    save_file(model.state_dict(), str(tmp_path / "m.safetensors"))
    fresh = ContextVAE(VAEConfig(**asdict(model.config)), seed=9)
    fresh.load_state_dict(load_file(str(tmp_path / "m.safetensors")))
    c, z = torch.randn(3, 2), torch.randn(3, 2)
    with torch.no_grad():
        for a, b in zip(model.decode_mixture(c, z), fresh.decode_mixture(c, z)):
            assert torch.equal(a, b)


def test_bad_decoder_config_raises():
    with pytest.raises(ValueError, match="decoder"):
        VAEConfig(situation_dim=1, decoder="laplace")
    with pytest.raises(ValueError, match="mixture_components"):
        VAEConfig(situation_dim=1, decoder="mixture", mixture_components=0)


# -- sampling ---------------------------------------------------------------------------------------

WEIGHTS = (0.2, 0.5, 0.3)
MEANS = (-10.0, 0.0, 10.0)
STDS = (0.5, 1.0, 2.0)


def _hand_mixture() -> ContextVAE:
    """1-d situation, K = 3, a linear decoder that ignores (c_prev, z): fixed weights, means and stds of
    the normalised residual; the normaliser left at unit scales (residual = raw step)."""
    model = ContextVAE(VAEConfig(situation_dim=1, latent_dim=1, decoder="mixture", mixture_components=3,
                                 decoder_min_logvar=-30.0, decoder_max_logvar=30.0))
    with torch.no_grad():
        model.decoder = nn.Linear(2, 9)
        model.decoder.weight.zero_()
        model.decoder.bias.copy_(torch.tensor([*np.log(WEIGHTS), *MEANS, *(2 * np.log(STDS))], dtype=torch.float32))
    return model


@pytest.mark.parametrize("make_gen", [lambda: torch.Generator().manual_seed(0), lambda: np.random.default_rng(0)],
                         ids=["torch", "numpy"])
def test_sampling_frequencies_match_the_weights(make_gen):
    """20000 draws from c = 5: component shares within 4 binomial standard errors (<= 0.0142) of the
    weights, each component's spread within 5% of its std."""
    model, n = _hand_mixture(), 20_000
    with torch.no_grad():
        step = (model.sample_next(torch.full((n, 1), 5.0), torch.zeros(n, 1), make_gen()) - 5.0).numpy()[:, 0]
    which = np.digitize(step, [-5.0, 5.0])  # components 10 stds apart: the draw's component is unambiguous
    for k, (w, mu, sd) in enumerate(zip(WEIGHTS, MEANS, STDS)):
        share = np.mean(which == k)
        assert abs(share - w) < 4 * math.sqrt(w * (1 - w) / n), (k, share, w)
        assert abs(step[which == k].mean() - mu) < 0.05 * sd * 4 and abs(step[which == k].std() / sd - 1) < 0.05


def test_decode_gives_the_mixture_moments():
    model = _hand_mixture()
    with torch.no_grad():
        mean, logvar = model.decode(torch.tensor([[5.0]]), torch.zeros(1, 1))
    w, mu, sd = np.array(WEIGHTS), np.array(MEANS), np.array(STDS)
    m = float(w @ mu)
    assert float(mean) == pytest.approx(5.0 + m, abs=1e-4)
    assert float(logvar.exp()) == pytest.approx(float(w @ (sd ** 2 + (mu - m) ** 2)), rel=1e-4)


# -- training on a jump process ----------------------------------------------------------------------

JUMP_Z = np.array([[1.0, 0.15]])
"""The goal pattern (jump size, jump probability): stay, or jump forward by 1 m; never backward. One
pattern, so what is checked is the decoder's family, not how well the encoder tells patterns apart."""
T_JUMP, JUMP = 40, 0.5


@pytest.fixture(scope="module")
def jump_vaes():
    """One VAE per decoder, 600 steps each on 128 sequences (about 10 s per VAE on one core)."""
    seqs = GoalJumpProcess().sample(np.repeat(JUMP_Z, 128, axis=0), T_JUMP, np.random.default_rng(0))
    out = {}
    for decoder in ("gaussian", "mixture"):
        model = ContextVAE(VAEConfig(situation_dim=1, hidden=16, batch_size=32, lr=3e-3, kl_weight=0.3,
                                     decoder=decoder, mixture_components=3), seed=0)
        trainer, rng = VAETrainer(model), np.random.default_rng(1)
        history = [trainer.update(seqs, 100, rng) for _ in range(6)]
        model.eval()
        out[decoder] = model, history
    return out


def test_mixture_elbo_decreases_on_a_jump_process(jump_vaes):
    """The mixture can put a narrow component on 'no move': its NLL falls far below the Gaussian's."""
    _, history = jump_vaes["mixture"]
    losses = [h["loss"] for h in history]
    assert losses[-1] < losses[0] - 1.0, losses
    assert history[-1]["nll"] < jump_vaes["gaussian"][1][-1]["nll"] - 1.0


def test_decoder_check_mixture_imagines_jump_rate_and_sign(jump_vaes):
    """Fresh sequences of the pattern, z = their full-sequence belief. Truth: jump rate h, no backward
    jump. Gaussian: > 3% imagined backward jumps of more than 0.5 m (measured: 3.4%). Mixture: < 1%
    backward (0.0%), jump rate within 0.04 of the truth (0.139 against 0.155), drift within 0.05 m of
    the true one (0.122 against 0.155 m: its jumps come a little short after 600 steps), and closer to
    the true step distribution than the Gaussian in Wasserstein distance and NLL."""
    seqs = GoalJumpProcess().sample(np.repeat(JUMP_Z, 64, axis=0), T_JUMP, np.random.default_rng(10))
    gauss = decoder_check(jump_vaes["gaussian"][0], seqs, jump=JUMP, seed=0)
    mix = decoder_check(jump_vaes["mixture"][0], seqs, jump=JUMP, seed=0)
    assert gauss["true_backward_jumps"] == 0.0 and abs(gauss["true_jump_rate"] - JUMP_Z[0, 1]) < 0.03
    assert gauss["imagined_backward_jumps"] > 0.03, gauss
    assert mix["imagined_backward_jumps"] < 0.01, mix
    assert abs(mix["imagined_jump_rate"] - mix["true_jump_rate"]) < 0.04, mix
    assert abs(mix["imagined_mean_step"] - mix["true_mean_step"]) < 0.05, mix
    assert mix["step_wasserstein"] < gauss["step_wasserstein"] and mix["nll"] < gauss["nll"]


def test_decoder_check_on_a_known_decoder():
    """The hand mixture (steps -10, 0, +10 w.p. 0.2, 0.5, 0.3) against sequences that stay put: the true
    steps are all 0, the imagined jump shares are the weights, the decoder mean is 1 above the truth."""
    model = _hand_mixture()
    seqs = np.full((4, 501, 1), 5.0)
    r = decoder_check(model, seqs, jump=5.0, seed=0, samples=4)
    assert r["num_transitions"] == 2000 and r["true_jump_rate"] == 0.0 and r["true_mean_step"] == 0.0
    assert r["imagined_backward_jumps"] == pytest.approx(0.2, abs=0.02)
    assert r["imagined_forward_jumps"] == pytest.approx(0.3, abs=0.02)
    assert r["rmse_decoder_mean"] == pytest.approx(1.0, abs=1e-4) and r["rmse_last_value"] == 0.0
    nll0 = -math.log(sum(w * _normal_pdf(0.0, mu, sd ** 2) for w, mu, sd in zip(WEIGHTS, MEANS, STDS)))
    assert r["nll"] == pytest.approx(nll0, rel=1e-4)
    with pytest.raises(ValueError, match="channels"):
        decoder_check(model, seqs, channels=(1,))


class _FixedBeliefs:
    """Stands in for a VAE whose full-sequence belief means are given (log-variance 0)."""

    def __init__(self, final_means: np.ndarray):
        self.final = torch.tensor(final_means, dtype=torch.float32)

    def beliefs(self, c):
        mean = self.final[:, None].expand(-1, c.shape[1], -1)
        return mean, torch.zeros_like(mean)


def test_belief_separation_on_known_beliefs():
    """Two patterns, belief means at (-1, 0) and (+1, 0) with within-pattern std 0.1 per dim: between
    variance 1, within 2 * 0.01, so the ratio is about 50 and the nearest centroid always right; the same
    beliefs for both patterns: ratio near 0, accuracy near chance. KL at mean m, variance 1: |m|^2 / 2."""
    from lab.checks.decoder_check import belief_separation

    rng = np.random.default_rng(0)
    labels = np.repeat([[1.0, 0.1], [-1.0, 0.1]], 200, axis=0)
    centres = np.repeat([[-1.0, 0.0], [1.0, 0.0]], 200, axis=0)
    noise = 0.1 * rng.standard_normal((400, 2))
    seqs = np.zeros((400, 3, 1))
    r = belief_separation(_FixedBeliefs(centres + noise), seqs, labels)
    assert 40 < r["between_over_within"] < 60 and r["nearest_centroid_accuracy"] == 1.0 and r["chance"] == 0.5
    assert r["belief_kl"] == pytest.approx(0.5 * np.mean(((centres + noise) ** 2).sum(1)), rel=1e-4)
    same = belief_separation(_FixedBeliefs(noise), seqs, labels)
    assert same["between_over_within"] < 0.05 and abs(same["nearest_centroid_accuracy"] - 0.5) < 0.1


def test_relabel_draws_from_the_mixture():
    """Off-dynamics relabelling with the hand mixture: c~ - c falls on the components -10, 0, +10 with
    their weights (4 binomial standard errors over 20000 tuples), whatever the test belief."""
    from cogol_ros.learn.offdyn import TestBeliefs, relabel

    model, n = _hand_mixture(), 20_000
    beliefs = TestBeliefs(torch.tensor([[0.5], [-1.0]]), torch.tensor([[-2.0], [-2.0]]))
    c = np.linspace(-3.0, 3.0, n)[:, None]
    b, c_next = relabel(model, beliefs, c, torch.Generator().manual_seed(0))
    assert b.shape == (n, 2) and c_next.shape == (n, 1)
    which = np.digitize((c_next - c)[:, 0], [-5.0, 5.0])
    for k, w in enumerate(WEIGHTS):
        assert abs(np.mean(which == k) - w) < 4 * math.sqrt(w * (1 - w) / n)
