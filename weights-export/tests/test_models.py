import torch

from s2m_export.config import DenoiserConfig, EcapaConfig, preset
from s2m_export.ecapa_tdnn import ECAPA_TDNN
from s2m_export.export import random_model
from s2m_export.mdm import MDM, guided, positional_encoding


def test_ecapa_base_config_counts():
    sd = ECAPA_TDNN(EcapaConfig()).state_dict()
    assert len(sd) == 138
    assert sum(v.numel() for v in sd.values()) == 7_177_408
    for k in ("blocks.0.conv.weight", "blocks.1.tdnn1.conv.weight",
              "blocks.1.res2net_block.blocks.6.norm.bias", "blocks.3.se_block.conv2.weight",
              "mfa.conv.weight", "asp.tdnn.conv.weight", "asp.conv.bias", "asp_norm.weight",
              "fc.weight"):
        assert k in sd, k
    assert tuple(sd["blocks.0.conv.weight"].shape) == (512, 80, 5)
    assert tuple(sd["asp.tdnn.conv.weight"].shape) == (128, 4608, 1)
    assert tuple(sd["fc.weight"].shape) == (512, 3072, 1)


def test_ecapa_capture_and_unit_norm():
    m = random_model(preset("tiny"), 0)
    cap = {}
    with torch.no_grad():
        e = m.prosody_encoder(torch.randn(1, 9, 80), capture=cap)
    assert set(cap) == {"blocks.0", "blocks.1", "blocks.2", "blocks.3", "mfa", "asp", "asp_norm", "fc"}
    assert cap["mfa"].shape == (1, 48, 9) and cap["asp"].shape == (1, 96) and e.shape == (1, 16)
    # the embedding is fc / ||fc||: max abs <= 1e-6 (float32 rounding of the division)
    torch.testing.assert_close(e, cap["fc"] / cap["fc"].norm(dim=-1, keepdim=True), rtol=0, atol=1e-6)
    with torch.no_grad():  # F = 1 works
        assert m.prosody_encoder(torch.randn(1, 1, 80)).shape == (1, 16)


def test_mdm_names_and_pe_not_persistent():
    sd = MDM(DenoiserConfig()).state_dict()
    assert not any("pe" == k.split(".")[-1] for k in sd)
    for k in ("input_process.poseEmbedding.weight", "embed_timestep.time_embed.0.weight",
              "embed_timestep.time_embed.2.bias", "embed_prosody.weight",
              "seqTransEncoder.layers.7.self_attn.in_proj_weight",
              "seqTransEncoder.layers.0.linear1.weight", "seqTransEncoder.layers.0.norm2.bias",
              "output_process.poseFinal.bias"):
        assert k in sd, k
    assert tuple(sd["seqTransEncoder.layers.0.self_attn.in_proj_weight"].shape) == (1536, 512)


def test_positional_encoding_interleaved():
    pe = positional_encoding(10, 8)
    assert pe[0, 0] == 0 and pe[0, 1] == 1  # sin(0), cos(0) interleaved
    torch.testing.assert_close(pe[3, 2], torch.sin(torch.tensor(3.0) * torch.exp(torch.tensor(2.0) * (-torch.log(torch.tensor(10000.0)) / 8))))


def test_null_condition_is_embed_prosody_bias():
    m = random_model(preset("tiny"), 0)
    den = m.denoiser
    x, t = torch.randn(1, 6, 129), torch.tensor([123])
    p = torch.randn(1, 16)
    cap = {}
    with torch.no_grad():
        den(x, t, p, uncond=True, capture=cap)
        want = den.embed_timestep(den.pe[t]) + den.embed_prosody.bias
    assert torch.equal(cap["token"], want)
    assert cap["input"].shape == (1, 7, 32) and cap["x0"].shape == (1, 6, 129)


def test_uncond_mask_and_cfg():
    m = random_model(preset("tiny"), 1)
    den = m.denoiser
    x, t, p = torch.randn(2, 4, 129), torch.tensor([5, 5]), torch.randn(2, 16)
    with torch.no_grad():
        both = den(x, t, p, uncond=torch.tensor([False, True]))
        c = den(x, t, p, uncond=False)
        n = den(x, t, p, uncond=True)
        g = guided(den, x, t, p, 2.5)
        assert torch.equal(guided(den, x, t, p, 1.0), c)
    torch.testing.assert_close(both[0], c[0], rtol=0, atol=1e-6)
    torch.testing.assert_close(both[1], n[1], rtol=0, atol=1e-6)
    # CFG in MDM's algebraic form: max abs <= 1e-5 (batched vs separate forwards, see above)
    torch.testing.assert_close(g, n + 2.5 * (c - n), rtol=0, atol=1e-5)


def test_random_layers_differ():
    m = random_model(preset("tiny"), 0)
    sd = m.denoiser.state_dict()
    a = sd["seqTransEncoder.layers.0.linear1.weight"]
    b = sd["seqTransEncoder.layers.1.linear1.weight"]
    assert not torch.equal(a, b)
    assert not torch.equal(sd["seqTransEncoder.layers.0.norm1.weight"], torch.ones(32))


def test_band_mask_and_locality():
    """attn_window: the mask cuts exactly the frame pairs more than W apart (never the
    condition token's row or column); with one layer, moving frame 20 leaves every frame more
    than W from it unchanged and moves the others; W = 0 is MDM's full attention."""
    from s2m_export.mdm import band_mask

    assert band_mask(10, 0) is None
    m = band_mask(10, 2)
    for i in range(10):
        for j in range(10):
            assert bool(m[i, j]) == (i > 0 and j > 0 and abs(i - j) > 2), (i, j)
    torch.manual_seed(0)
    cfg = DenoiserConfig(latent_dim=32, num_heads=2, num_layers=1, ff_size=64, prosody_dim=16,
                         attn_window=3)
    den = MDM(cfg).eval()
    x = torch.randn(1, 40, 129)
    t, p = torch.tensor([9]), torch.randn(1, 16)
    x2 = x.clone()
    x2[0, 19] += 1.0  # frame 20 = token 20
    with torch.no_grad():
        moved = (den(x2, t, p) - den(x, t, p)).abs().amax(-1)[0]
    for f in range(40):
        assert bool(moved[f] == 0) == (abs(f + 1 - 20) > 3), (f + 1, float(moved[f]))


def test_attn_window_in_config_json():
    """Omitted from the JSON at 0 (earlier files keep their bytes), written and read back
    otherwise; negative windows and windows past max_len are rejected."""
    from s2m_export.config import ModelConfig

    cfg = preset("tiny")
    assert "attn_window" not in cfg.to_json_dict()["denoiser"]
    assert ModelConfig.from_json_dict(cfg.to_json_dict()).denoiser.attn_window == 0
    cfg.denoiser.attn_window = 8
    j = cfg.to_json_dict()
    assert j["denoiser"]["attn_window"] == 8
    assert ModelConfig.from_json_dict(j).denoiser.attn_window == 8
    for bad in (-1, j["denoiser"]["max_len"] + 1):
        j["denoiser"]["attn_window"] = bad
        try:
            ModelConfig.from_json_dict(j)
        except ValueError as e:
            assert "attn_window" in str(e)
        else:
            raise AssertionError(f"attn_window {bad} was accepted")
