import json

import pytest
import torch
from safetensors import safe_open

from s2m_export import cli
from s2m_export.config import ModelConfig, preset
from s2m_export.export import load, make_random_config, random_model, read, save, save_tensors
from s2m_export.make_fixtures import FIXTURE_DATE

from conftest import FIXTURES


def test_export_load_roundtrip(tmp_path):
    cfg = make_random_config("tiny", 3, "2026-01-01", "test")
    m = random_model(cfg, 3)
    p = tmp_path / "m.safetensors"
    save(m, p)
    back = load(p)
    a, b = m.tensors(), back.tensors()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert back.cfg == cfg
    with safe_open(str(p), framework="pt") as f:
        meta = f.metadata()
    assert meta["format"] == "s2m" and meta["format_version"] == "1"
    js = json.loads(meta["config"])
    assert js["format_version"] == 1 and js["provenance"]["seed"] == 3
    assert ModelConfig.from_json_dict(js) == cfg
    assert not any(k.endswith(".pe") for k in a)
    assert sum(k.startswith("prosody_encoder.") for k in a) == 138


def test_half_stores_the_networks_in_float16_and_the_statistics_in_float32(tmp_path):
    cfg = make_random_config("tiny", 3, "2026-01-01", "test")
    m = random_model(cfg, 3)
    p = tmp_path / "m16.safetensors"
    save(m, p, half=True)
    full = m.tensors()
    with safe_open(str(p), framework="pt") as f:
        raw = {k: f.get_tensor(k) for k in f.keys()}
    assert raw.keys() == full.keys()
    stats = {"gcmvn_mean", "gcmvn_std", "motion_mean", "motion_std"}
    for k, v in raw.items():
        want = torch.float32 if k in stats else torch.float16
        assert v.dtype == want, f"{k}: {v.dtype}, expected {want}"
    back = load(p).tensors()
    for k in full:  # exact: the f16 rounding of each weight, nothing else
        ref = full[k] if k in stats else full[k].half().float()
        assert torch.equal(back[k], ref), k
    assert sum(v.dtype == torch.float16 for v in raw.values()) > 100
    save(m, tmp_path / "m32.safetensors")
    assert p.stat().st_size < 0.6 * (tmp_path / "m32.safetensors").stat().st_size


def test_finalize_half_writes_float16_networks_with_the_metrics(tmp_path):
    cfg = make_random_config("tiny", 3, "2026-01-01", "test")
    save(random_model(cfg, 3), tmp_path / "m.safetensors")
    part = {"speed": 0.5, "autocorr5": 0.9}
    res = {"summary": {"FGD": 1.0, "Var": 0.01, "MaxV": 0.4, "MaxV_real": 0.5,
                       "beat_align": 0.7, "beat_align_real": 0.8},
           "validation": {"clip": {"generated": {"body": part, "hands": part},
                                   "real": {"body": part, "hands": part}}},
           "config": {"sampler": "ddim", "steps": 50, "guidance": 2.5}}
    (tmp_path / "metrics.json").write_text(json.dumps(res))
    out = tmp_path / "final.safetensors"
    rc = cli.main(["finalize", str(tmp_path / "m.safetensors"), "--metrics",
                   str(tmp_path / "metrics.json"), "--half", "-o", str(out)])
    assert rc == 0
    with safe_open(str(out), framework="pt") as f:
        assert f.get_tensor("denoiser.output_process.poseFinal.weight").dtype == torch.float16
        assert f.get_tensor("motion_std").dtype == torch.float32
    assert load(out).cfg.provenance.metrics.startswith("validation clips, ddim-50, CFG 2.5: FGD 1.00")
    # Without --metrics the summary stays; halving a float16 file again changes nothing.
    again = tmp_path / "again.safetensors"
    assert cli.main(["finalize", str(out), "--half", "-o", str(again)]) == 0
    assert again.read_bytes() == out.read_bytes()


def test_cli_export_matches_fixture_model(tmp_path):
    p = tmp_path / "tiny.safetensors"
    rc = cli.main(["export", "--random", "--preset", "tiny", "--seed", "0", "--date", FIXTURE_DATE,
                   "-o", str(p)])
    assert rc == 0
    assert p.read_bytes() == (FIXTURES / "model_tiny.safetensors").read_bytes()


def test_strict_loader_errors(tmp_path):
    cfg = make_random_config("tiny", 0, "2026-01-01", "test")
    m = random_model(cfg, 0)
    t = m.tensors()
    bad = dict(t)
    bad["denoiser.extra.weight"] = torch.zeros(2)
    save_tensors(bad, cfg, tmp_path / "a.safetensors")
    with pytest.raises(ValueError, match="unused"):
        load(tmp_path / "a.safetensors")
    bad = dict(t)
    del bad["prosody_encoder.fc.bias"]
    save_tensors(bad, cfg, tmp_path / "b.safetensors")
    with pytest.raises(ValueError, match="missing"):
        load(tmp_path / "b.safetensors")
    bad = dict(t)
    bad["motion_std"] = torch.ones(128)
    save_tensors(bad, cfg, tmp_path / "c.safetensors")
    with pytest.raises(ValueError, match="motion_std"):
        load(tmp_path / "c.safetensors")


def test_presets_valid():
    for name in ("tiny", "demo", "paper"):
        c = preset(name)
        assert c.prosody_encoder.embed_dim == c.denoiser.prosody_dim
    p = preset("paper")
    assert p.denoiser.latent_dim == 512 and p.denoiser.num_layers == 8 and p.prosody_encoder.embed_dim == 512
    with pytest.raises(ValueError):
        preset("huge")


def test_read_reports_tensors():
    tensors, meta = read(FIXTURES / "model_tiny.safetensors")
    assert meta["format"] == "s2m" and "gcmvn_mean" in tensors
