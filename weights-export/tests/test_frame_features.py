"""Frame-level speech conditioning (ours): the features, the denoiser's frame path, condition
dropout, the config and the training data (weights-export/src/s2m_export/frame_features.py)."""

import numpy as np
import pytest
import torch

from s2m_export import frame_features as ff
from s2m_export.config import ModelConfig, frame_feature_dim, preset
from s2m_export.ecapa_tdnn import ECAPA_TDNN
from s2m_export.export import random_model
from s2m_export.mdm import MDM, guided


def _frames_cfg(kind="mfa+energy"):
    cfg = preset("tiny")
    cfg.denoiser.frame_features = kind
    cfg.denoiser.frame_dim = frame_feature_dim(kind, cfg.prosody_encoder.channels[-1])
    cfg.validate()
    return cfg


def test_energy_is_relative_and_follows_the_level():
    """A burst in frames 10-19 of silence-ish audio: its frames are near the top (value 1 at
    the loudest), the quiet ones at the floor (value -1); the change is positive at the
    onset and negative at the offset; gain does not move a value (rel 1e-6)."""
    n = 40
    rng = np.random.default_rng(0)
    a = 1e-5 * rng.standard_normal(ff.sample_bound(n)).astype(np.float32)
    a[ff.sample_bound(10):ff.sample_bound(20)] += 0.3 * np.sin(np.arange(ff.sample_bound(10)) * 0.07)
    e = ff.energy(a, n)
    assert e.shape == (n, 2) and e.dtype == np.float32
    assert e[:, 0].max() == pytest.approx(1.0) and np.all(e[:, 0] >= -1.0)
    assert np.all(e[12:18, 0] > 0.95) and np.all(e[:7, 0] < -0.9)
    assert e[9, 1] > 0.5 and e[20, 1] < -0.5
    np.testing.assert_allclose(ff.energy(a * 0.1, n), e, rtol=1e-5, atol=1e-5)
    # a frame's level reads frames n-1..n+1 only: moving frame 30's audio leaves frame 10 alone
    b = a.copy()
    b[ff.sample_bound(30):ff.sample_bound(31)] *= 1000.0
    assert ff.energy(b, n)[10, 0] == e[10, 0] and ff.energy(b, n)[30, 0] != e[30, 0]


def test_pooling_maps_100_fps_to_30_fps_exactly():
    """Motion frame n averages fbank frames [10n//3, 10(n+1)//3): 3, 3, 4, 3, 3, 4, ...;
    past the last fbank frame it takes the last one."""
    c, f = 2, 20
    h = np.stack([np.arange(f, dtype=np.float32), -np.arange(f, dtype=np.float32)])
    p = ff.pool_fbank_frames(h, 7)
    assert p.shape == (7, 2)
    np.testing.assert_array_equal(p[:3, 0], [1.0, 4.0, 7.5])  # frames 0-2, 3-5, 6-9
    np.testing.assert_array_equal(p[:, 1], -p[:, 0])
    assert p[6, 0] == 19.0  # 10·6//3 = 20 ≥ F: the last frame
    assert ff.pool_fbank_frames(h, 1).shape == (1, c)


def test_features_of_a_window_come_from_its_own_samples():
    cfg = _frames_cfg()
    m = random_model(cfg, 0)
    rng = np.random.default_rng(1)
    a = (0.1 * rng.standard_normal(16000)).astype(np.float32)
    n = 24
    e, f = ff.of_audio(m, a, n)
    assert f.shape == (n, cfg.denoiser.frame_dim) and e.shape == (16,)
    # the samples after frame n are not read
    a2 = a.copy()
    a2[ff.sample_bound(n):] = 0.5
    e2, f2 = ff.of_audio(m, a2, n)
    assert torch.equal(e, e2) and np.array_equal(f, f2)
    # a one-frame shift of the audio changes them
    _, f3 = ff.of_audio(m, a[ff.sample_bound(1):], n)
    assert not np.allclose(f3, f, atol=1e-3)
    # mfa first, then the energy pair
    np.testing.assert_array_equal(f[:, -2:], ff.energy(a[:ff.sample_bound(n)], n))


def test_frame_path_null_branch_and_cfg():
    """Frame embedding added per frame; the null branch gets exactly embed_frames.bias on every
    frame (features zeroed with the prosody vector, as condition dropout does in training)."""
    cfg = _frames_cfg()
    den = random_model(cfg, 2).denoiser
    x, t = torch.randn(2, 5, 129), torch.tensor([7, 7])
    p, fr = torch.randn(2, 16), torch.randn(2, 5, cfg.denoiser.frame_dim)
    cap = {}
    with torch.no_grad():
        both = den(x, t, p, uncond=torch.tensor([False, True]), frames=fr, capture=cap)
        torch.testing.assert_close(cap["frame_emb"][0], den.embed_frames(fr[0]), rtol=0, atol=0)
        assert torch.equal(cap["frame_emb"][1], den.embed_frames.bias.expand(5, -1))
        n = den(x, t, p, uncond=True, frames=torch.zeros_like(fr))
        torch.testing.assert_close(both[1], n[1], rtol=0, atol=1e-6)
        c = den(x, t, p, uncond=False, frames=fr)
        other = den(x, t, p, uncond=False, frames=fr.flip(1))
        assert not torch.allclose(c, other, atol=1e-4), "the frame features did not matter"
        g = guided(den, x, t, p, 2.5, frames=fr)
        null = den(x, t, p, uncond=True, frames=fr)
        torch.testing.assert_close(g, null + 2.5 * (c - null), rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="frame features must be"):
        den(x, t, p)
    with pytest.raises(ValueError, match="no frame features"):
        random_model(preset("tiny"), 0).denoiser(x, t, p, frames=fr)


def test_frame_config_json_and_validation():
    cfg = preset("tiny")
    assert "frame_features" not in cfg.to_json_dict()["denoiser"]
    assert "frame_dim" not in cfg.to_json_dict()["denoiser"]
    cfg = _frames_cfg("energy")
    j = cfg.to_json_dict()
    assert (j["denoiser"]["frame_features"], j["denoiser"]["frame_dim"]) == ("energy", 2)
    assert ModelConfig.from_json_dict(j).denoiser.frame_dim == 2
    assert _frames_cfg().denoiser.frame_dim == 48 + 2
    j["denoiser"]["frame_dim"] = 3
    with pytest.raises(ValueError, match="frame_dim"):
        ModelConfig.from_json_dict(j)
    j["denoiser"]["frame_features"] = "pitch"
    with pytest.raises(ValueError, match="frame_features"):
        ModelConfig.from_json_dict(j)


def test_init_from_a_model_without_frame_features_starts_at_its_predictions():
    from s2m_export.train.denoiser import load_init

    base = random_model(preset("tiny"), 3).denoiser
    cfg = _frames_cfg()
    new = MDM(cfg.denoiser)
    load_init(new, base.state_dict(), log=lambda m: None)
    new.eval()
    x, t, p = torch.randn(1, 6, 129), torch.tensor([300]), torch.randn(1, 16)
    fr = torch.randn(1, 6, cfg.denoiser.frame_dim)
    with torch.no_grad():
        torch.testing.assert_close(new(x, t, p, frames=fr), base(x, t, p), rtol=0, atol=0)
    with pytest.raises(RuntimeError):  # anything else missing is still an error
        sd = base.state_dict()
        del sd["embed_prosody.bias"]
        load_init(new, sd, log=lambda m: None)


def test_condition_dropout_drops_both(monkeypatch):
    """`losses` passes the same drop mask for the prosody vector and the frame features: with
    cond_drop_prob 1 the model sees the null condition on both."""
    from s2m_export.diffusion import Schedule
    from s2m_export.train.denoiser import TrainConfig, losses

    seen = {}

    class Spy(torch.nn.Module):
        def forward(self, x, t, e, uncond=False, frames=None):
            seen["uncond"], seen["frames"] = uncond, frames
            return x

    sched = Schedule.make("", steps=1000)
    x0, e, fr = torch.randn(3, 8, 129), torch.randn(3, 16), torch.randn(3, 8, 4)
    tc = TrainConfig(cond_drop_prob=1.0)
    losses(Spy(), sched, x0, e, tc, torch.Generator().manual_seed(0), fr)
    assert seen["uncond"].all() and seen["frames"] is fr


def test_pos_offset_shifts_the_frames_pe_rows_only():
    """`pos_offset` 0 is the plain forward bit for bit; offset k gives frame n pe[1 + k + n]
    (the condition token keeps pe[0]), which is what a forward over k more leading frames
    would see - checked on the captured input sequence."""
    den = random_model(preset("tiny"), 4).denoiser
    x, t, p = torch.randn(2, 6, 129), torch.tensor([9, 9]), torch.randn(2, 16)
    with torch.no_grad():
        assert torch.equal(den(x, t, p, pos_offset=torch.tensor([0, 0])), den(x, t, p))
        cap, ref = {}, {}
        den(x, t, p, pos_offset=torch.tensor([0, 3]), capture=cap)
        den(x, t, p, capture=ref)
    h = cap["input"]
    assert torch.equal(h[0], ref["input"][0])
    assert torch.equal(h[1, 0], ref["input"][1, 0])  # the token: pe[0]
    want = ref["input"][1, 1:] - den.pe[1:7] + den.pe[4:10]
    torch.testing.assert_close(h[1, 1:], want, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="max_len"):
        den(x, t, p, pos_offset=torch.tensor([0, den.cfg.max_len]))


def test_losses_draw_position_offsets_only_when_asked():
    from s2m_export.diffusion import Schedule
    from s2m_export.train.denoiser import TrainConfig, losses

    seen = []

    class Spy(torch.nn.Module):
        def forward(self, x, t, e, uncond=False, pos_offset=None):
            seen.append(pos_offset)
            return x

    sched = Schedule.make("", steps=1000)
    x0, e = torch.randn(64, 8, 129), torch.randn(64, 16)
    losses(Spy(), sched, x0, e, TrainConfig(), torch.Generator().manual_seed(0))
    losses(Spy(), sched, x0, e, TrainConfig(pos_offset=50), torch.Generator().manual_seed(0))
    assert seen[0] is None
    assert seen[1].shape == (64,) and int(seen[1].min()) >= 0 and int(seen[1].max()) <= 50
    assert len(set(seen[1].tolist())) > 10


def test_splice_switches_frame_features_at_the_cut():
    """`--aug-splice 1`: after the cut, a window's frame features are the next window's (the
    batch rolled by one), before it its own - the same cut as the motion's."""
    from s2m_export.train.denoiser import TrainConfig, augment

    b, n = 4, 48
    x0 = torch.randn(b, n, 129)
    fr = torch.arange(b, dtype=torch.float32).view(b, 1, 1).expand(b, n, 3).clone()
    x, f = augment(x0, TrainConfig(aug_splice=1.0), torch.Generator().manual_seed(3), fr)
    for i in range(b):
        own = (f[i, :, 0] == i).nonzero().flatten()
        other = (f[i, :, 0] == (i - 1) % b).nonzero().flatten()
        assert len(own) + len(other) == n and own.max() < other.min()
        cut = int(other.min())
        assert n // 4 <= cut < 3 * n // 4
        # the motion follows the other window from the same cut (up to the fade's offset)
        d = x[i, cut + 6:] - x0[(i - 1) % b, cut + 6:]
        assert torch.allclose(d, torch.zeros_like(d), atol=1e-6)
    assert augment(x0, TrainConfig(), torch.Generator(), fr)[1] is fr


def test_mfa_norm_standardises_each_channel_over_the_window():
    """"mfa-norm+energy": the pooled mfa channels standardised over the window (the same
    numbers as the Rust test `standardise_matches_the_python_reference_values`), the energy
    pair as in "mfa+energy"; the config accepts it with the same width."""
    p = ff.standardise(np.array([[1, 7], [2, 7], [3, 7], [4, 7]], np.float32))
    np.testing.assert_allclose(p[:, 0], [-1.341587, -0.4471957, 0.4471957, 1.341587], atol=1e-6)
    assert np.all(p[:, 1] == 0)
    cfg = _frames_cfg("mfa-norm+energy")
    assert cfg.denoiser.frame_dim == 50
    m = random_model(cfg, 0)
    a = (0.1 * np.random.default_rng(2).standard_normal(16000)).astype(np.float32)
    _, f = ff.of_audio(m, a, 20)
    _, raw = ff.of_audio(random_model(_frames_cfg(), 0), a, 20)
    np.testing.assert_allclose(f[:, :48], ff.standardise(raw[:, :48]), atol=1e-6)
    np.testing.assert_array_equal(f[:, 48:], raw[:, 48:])
    np.testing.assert_allclose(f[:, :48].mean(0), 0, atol=1e-5)
