import numpy as np
import pytest
import torch

from s2m_export import diffusion as D


def test_cosine_schedule_check_values():
    b = D.cosine_betas(1000)
    s = D.Schedule.from_betas(b, np.arange(1000))
    assert b[0] == pytest.approx(4.128422482196914e-05, rel=1e-12)
    assert b[999] == 0.999
    assert s.alphas_cumprod[999] == pytest.approx(2.4287669070348567e-09, rel=1e-9)


def test_respacing_examples():
    kept, rule = D.space_timesteps(1000, "ddim10")
    assert kept == list(range(0, 1000, 100)) and rule == "ddim"
    kept, rule = D.space_timesteps(1000, "25")
    assert rule == "sections" and len(kept) == 25
    assert 166 in kept and 832 in kept and 167 not in kept and 833 not in kept
    assert kept[0] == 0 and kept[-1] == 999
    kept, _ = D.space_timesteps(1000, "10,15")
    assert len(kept) == 25 and kept[0] == 0 and kept[9] == 499 and kept[10] == 500
    assert D.space_timesteps(1000, "")[0] == list(range(1000))


def test_ddim_fallback_when_no_stride():
    # T = 1000, K = 37: no stride gives exactly 37 -> one section of 37.
    assert not any(len(range(0, 1000, s)) == 37 for s in range(1, 1000))
    kept, rule = D.space_timesteps(1000, "ddim37")
    assert rule == "sections" and len(kept) == 37 and kept[0] == 0 and kept[-1] == 999
    kept, rule = D.space_timesteps(1000, "ddim1")
    assert kept == [0] and rule == "sections"


def test_respaced_betas_rebuilt_from_alphas_cumprod():
    full = D.Schedule.from_betas(D.cosine_betas(1000), np.arange(1000))
    s = D.Schedule.make("ddim10")
    assert s.timesteps.tolist() == list(range(0, 1000, 100))
    np.testing.assert_allclose(s.alphas_cumprod, full.alphas_cumprod[::100], rtol=1e-12)
    assert s.alphas_cumprod_prev[0] == 1.0 and s.posterior_variance[0] == 0.0
    assert s.posterior_log_variance_clipped[0] == np.log(s.posterior_variance[1])
    t = D.Schedule.make("")
    np.testing.assert_allclose(t.betas, full.betas, rtol=3e-13, atol=0)


class _Oracle:
    """A denoiser that always predicts the same x0, recording the timesteps it was called with."""

    def __init__(self, x0):
        self.x0, self.calls = x0, []

    def __call__(self, x, t):
        self.calls.append(int(t[0]))
        return self.x0.expand_as(x).clone()


@pytest.mark.parametrize("eta", [0.0, 0.5, 1.0])
def test_ddim_last_step_returns_x0(eta):
    torch.manual_seed(0)
    x0 = torch.randn(1, 5, 129)
    sched = D.Schedule.make("ddim10")
    oracle = _Oracle(x0)
    nz = torch.randn(11, 5, 129)
    out = D.sample(oracle, sched, nz, sampler="ddim", eta=eta)
    # At the last step abar_prev = 1, sigma = 0: x_prev = x0_hat (up to float32 rounding).
    torch.testing.assert_close(out, x0[0], rtol=0, atol=1e-6)
    assert oracle.calls == list(range(900, -1, -100))  # ORIGINAL indices, noisiest first


def test_ddim_eta0_ignores_z_and_ddpm_uses_it():
    torch.manual_seed(1)
    sched = D.Schedule.make("ddim10")

    def den(x, t):
        return 0.5 * x

    a, b = torch.randn(11, 3, 129), torch.randn(11, 3, 129)
    b[0] = a[0]
    assert torch.equal(D.sample(den, sched, a, "ddim", 0.0), D.sample(den, sched, b, "ddim", 0.0))
    assert not torch.equal(D.sample(den, sched, a, "ddpm"), D.sample(den, sched, b, "ddpm"))
    # The z of the last step (t = 0) is never used by DDPM either.
    c = a.clone()
    c[10] = 0
    assert torch.equal(D.sample(den, sched, a, "ddpm"), D.sample(den, sched, c, "ddpm"))


def test_ddpm_step_float32_reference_order():
    sched = D.Schedule.make("ddim10")
    x0, xt, z = torch.randn(4, 129), torch.randn(4, 129), torch.randn(4, 129)
    j = 3
    c1 = torch.tensor(sched.posterior_mean_coef1[j]).float()
    c2 = torch.tensor(sched.posterior_mean_coef2[j]).float()
    lv = torch.tensor(sched.posterior_log_variance_clipped[j]).float()
    want = (c1 * x0 + c2 * xt) + torch.exp(0.5 * lv) * z
    assert torch.equal(D.ddpm_step(sched, j, x0, xt, z), want)


def test_noise_shape_checked():
    with pytest.raises(ValueError, match="K\\+1"):
        D.sample(lambda x, t: x, D.Schedule.make("ddim10"), torch.zeros(5, 2, 129))
