import json

import pytest
import torch

from s2m_export import cli
from s2m_export.config import EcapaConfig, preset
from s2m_export.convert_seamless import convert, gcmvn_stats, load_encoder
from s2m_export.ecapa_tdnn import ECAPA_TDNN
from s2m_export.export import load, make_random_config, random_model, read, save


@pytest.fixture(scope="module")
def seamless_encoder():
    torch.manual_seed(5)
    return ECAPA_TDNN(EcapaConfig()).state_dict()


@pytest.fixture(scope="module")
def denoiser_512(tmp_path_factory):
    cfg = make_random_config("tiny", 9, "2026-01-01", "test")
    cfg.prosody_encoder.embed_dim = 512
    cfg.denoiser.prosody_dim = 512
    m = random_model(cfg, 9)
    p = tmp_path_factory.mktemp("den") / "den.safetensors"
    save(m, p)
    return p, m


@pytest.mark.parametrize("prefix,nested", [
    ("encoder_frontend.prosody_encoder.", False),
    ("prosody_encoder_model.", True),
])
def test_convert_lossless(tmp_path, seamless_encoder, denoiser_512, prefix, nested):
    state = {prefix + k: v for k, v in seamless_encoder.items()}
    state["decoder.some.weight"] = torch.zeros(3)  # other parts of the checkpoint are ignored
    ckpt = tmp_path / "ckpt.pt"
    torch.save({"model": state} if nested else state, ckpt)
    den_path, den = denoiser_512
    out = tmp_path / "out.safetensors"
    assert cli.main(["convert-seamless", str(ckpt), "--denoiser", str(den_path), "-o", str(out),
                     "--date", "2026-01-02"]) == 0
    m = load(out)  # strict
    for k, v in seamless_encoder.items():
        assert torch.equal(m.prosody_encoder.state_dict()[k], v), k
    for k, v in den.denoiser.state_dict().items():
        assert torch.equal(m.denoiser.state_dict()[k], v), k
    mean, std = gcmvn_stats()
    assert torch.equal(m.gcmvn_mean, mean) and torch.equal(m.gcmvn_std, std)
    assert m.gcmvn_mean[0].item() == pytest.approx(9.023406257490224, rel=1e-7)
    assert m.gcmvn_std[0].item() == pytest.approx(3.729248515707457, rel=1e-7)
    assert torch.equal(m.motion_std, den.motion_std)
    assert m.cfg.prosody_encoder == EcapaConfig()
    assert prefix in m.cfg.provenance.data and "vocoder_pretssel.yaml" in m.cfg.provenance.data


def test_encoder_only(tmp_path, seamless_encoder):
    ckpt = tmp_path / "ckpt.pt"
    torch.save({"encoder_frontend.prosody_encoder." + k: v for k, v in seamless_encoder.items()}, ckpt)
    out = tmp_path / "enc.safetensors"
    convert(ckpt, out, encoder_only=True, date="2026-01-02")
    enc, mean, std = load_encoder(out)
    for k, v in seamless_encoder.items():
        assert torch.equal(enc.state_dict()[k], v)
    _, meta = read(out)
    assert meta["format"] == "s2m-encoder" and json.loads(meta["config"])["audio"]["sample_rate"] == 16000


def test_convert_errors(tmp_path, seamless_encoder, denoiser_512):
    ckpt = tmp_path / "bad.pt"
    torch.save({"something.else": torch.zeros(1)}, ckpt)
    with pytest.raises(ValueError, match="no tensors under"):
        convert(ckpt, tmp_path / "o.safetensors", encoder_only=True)
    state = {"prosody_encoder_model." + k: v for k, v in seamless_encoder.items()}
    del state["prosody_encoder_model.fc.bias"]
    torch.save(state, ckpt)
    with pytest.raises(ValueError, match="missing"):
        convert(ckpt, tmp_path / "o.safetensors", encoder_only=True)
    with pytest.raises(ValueError, match="--denoiser"):
        convert(ckpt, tmp_path / "o.safetensors")
    tiny = tmp_path / "tiny.safetensors"
    save(random_model(make_random_config("tiny", 0, "2026-01-01", "t"), 0), tiny)
    good = tmp_path / "good.pt"
    torch.save({"prosody_encoder_model." + k: v for k, v in seamless_encoder.items()}, good)
    with pytest.raises(ValueError, match="prosody_dim"):
        convert(good, tmp_path / "o.safetensors", denoiser=tiny)
    assert preset("tiny").denoiser.prosody_dim == 16
