import re

from safetensors import safe_open

from s2m_export.make_fixtures import FILES, make_fixtures

from conftest import FIXTURES


def test_make_fixtures_reproduces_committed_files(tmp_path):
    """Byte-identical on the machine that generated them (torch 2.11.0 CPU, 1 thread).
    On another CPU, float rounding in vectorised kernels may differ; then compare the
    tensors with the SPEC §9 bars instead of bytes."""
    written = make_fixtures(tmp_path)
    assert sorted(p.name for p in written) == sorted(FILES)
    total = 0
    for p in written:
        ref = FIXTURES / p.name
        assert ref.exists(), f"missing committed fixture {ref}"
        assert p.read_bytes() == ref.read_bytes(), f"{p.name} differs from the committed file"
        assert p.stat().st_size < 1_000_000
        total += p.stat().st_size
    assert total < 5_000_000


def test_readme_lists_every_file():
    text = (FIXTURES / "README.md").read_text()
    for name in FILES:
        assert f"`{name}`" in text, name


def test_documented_keys_present():
    def keys(name):
        with safe_open(str(FIXTURES / name), framework="pt") as f:
            return set(f.keys())

    den = keys("denoiser.safetensors")
    for k in ("x_t", "t", "prosody", "pe", "time_emb", "cond.token", "null.token", "cfg.x0",
              "cond.input", "null.layers.1", "cond.x0", "null.x0"):
        assert k in den, k
    ec = keys("ecapa.safetensors")
    for clip in ("f8", "f40"):
        for k in ("input", "blocks.0", "blocks.3", "mfa", "asp", "asp_norm", "fc", "embedding"):
            assert f"{clip}.{k}" in ec
        for k in ("blocks.0", "blocks.1", "blocks.2", "blocks.3", "mfa", "asp", "asp_norm", "fc",
                  "embedding"):
            assert f"{clip}_f64.{k}" in ec, f"{clip}_f64.{k}"
    assert {"frontend.wave", "frontend.fbank", "frontend.embedding"} <= ec
    fb = keys("fbank.safetensors")
    for case in ("chirp", "noise_burst", "silence", "clipping", "odd_length"):
        assert {f"{case}.wave", f"{case}.fbank_f64", f"{case}.fbank_f32"} <= fb
    assert {"short.wave", "gcmvn.input", "gcmvn.output"} <= fb
    rs = keys("resample.safetensors")
    assert all(f"sr{r}.{s}" in rs for r in (8000, 22050, 44100, 48000) for s in ("input", "output"))
    sc = keys("schedule.safetensors")
    assert len(sc) == 50 and all(re.match(r"^(t1000|ddim10|ddim50|sec25|sec10_15)\.", k) for k in sc)
    sa = keys("samples.safetensors")
    for run in ("ddpm1000", "ddim50_eta0", "ddim50_eta0.5", "ddpm50"):
        assert {f"{run}.seed", f"{run}.prosody", f"{run}.x0", f"{run}.motion"} <= sa
    assert {"noise.seed", "noise.head", "ddim10_injected.noise", "cli.wave"} <= sa


def test_ecapa_float64_reruns():
    from safetensors.torch import load_file

    ec = load_file(str(FIXTURES / "ecapa.safetensors"))
    for clip in ("f8", "f40"):
        for k in ("blocks.0", "blocks.3", "mfa", "asp_norm", "embedding"):
            a, b = ec[f"{clip}.{k}"], ec[f"{clip}_f64.{k}"]
            assert b.dtype.is_floating_point and b.element_size() == 8, f"{clip}_f64.{k} not float64"
            assert a.shape == b.shape
            # float32 PyTorch vs its float64 rerun: 1.9e-5 at worst (f40 frame 21)
            assert (a.double() - b).abs().max() < 5e-5, f"{clip}.{k}"


def test_ddpm50_run():
    from safetensors.torch import load_file

    sa = load_file(str(FIXTURES / "samples.safetensors"))
    assert sa["ddpm50.seed"].tolist() == [10]
    assert sa["ddpm50.x0"].shape == (12, 129) and sa["ddpm50.motion"].shape == (12, 129)
    assert abs(float(sa["ddpm50.prosody"].norm()) - 1.0) < 1e-6
