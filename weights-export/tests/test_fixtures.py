import re

from safetensors import safe_open

from s2m_export.make_fixtures import FILES, make_fixtures

from conftest import FIXTURES


# Regenerated vs committed fixtures, when the bytes differ (another CPU): rel L2 per float tensor.
# PyTorch's float32 kernels (MKL's vectorised log, MKL GEMM, oneDNN convolutions) round
# differently per CPU code path, and torchaudio builds its mel banks with a float32 log even on
# the float64 fbank path. The committed files come from an AVX-512 Xeon; measured against a set
# written on an AVX2 machine: rel L2 <= 1.2e-6 per tensor (max abs 7.7e-5 on log-mels of
# magnitude ~20, from 21 one-ulp differences in the mel matrix); schedule and model files stay
# byte-identical. 1e-5 is SPEC §9's denoiser bar.
REL_L2_BAR = 1e-5
# Ill-conditioned by construction, compared with a looser bar: the chirp's float32 fbank takes
# logs of mel energies ~1e-12 of the peak, where float32 rounding moves single cells by up to
# 1 nat (SPEC §9; the Rust test holds these cells to "no farther than torchaudio's own float64
# path" instead). Measured across the two CPUs: rel L2 7.0e-4.
ILL_CONDITIONED = {("fbank.safetensors", "chirp.fbank_f32"): 1e-2}


def _rel_l2(a, b):
    a, b = a.double(), b.double()
    return float((a - b).norm() / b.norm().clamp_min(1e-300))


def test_make_fixtures_reproduces_committed_files(tmp_path):
    """The committed generator reproduces the committed fixtures: byte-identical on a machine
    like the one that wrote them (torch 2.11.0 CPU, 1 thread); on another CPU the same files,
    keys, shapes, dtypes and metadata, integer tensors exact, and float tensors within
    REL_L2_BAR (see above for why bytes can differ)."""
    import torch
    from safetensors.torch import load_file

    written = make_fixtures(tmp_path)
    assert sorted(p.name for p in written) == sorted(FILES)
    total = 0
    for p in written:
        ref = FIXTURES / p.name
        assert ref.exists(), f"missing committed fixture {ref}"
        assert p.stat().st_size < 1_000_000
        total += p.stat().st_size
        if p.read_bytes() == ref.read_bytes():
            continue
        with safe_open(str(p), framework="pt") as f_new, safe_open(str(ref), framework="pt") as f_ref:
            assert f_new.metadata() == f_ref.metadata(), f"{p.name}: metadata differs"
        new, old = load_file(str(p)), load_file(str(ref))
        assert sorted(new) == sorted(old), f"{p.name}: keys differ"
        worst = (0.0, None)
        for k, a in new.items():
            b = old[k]
            assert a.dtype == b.dtype and a.shape == b.shape, f"{p.name} {k}: {a.dtype}{tuple(a.shape)} vs {b.dtype}{tuple(b.shape)}"
            if not a.dtype.is_floating_point:
                assert torch.equal(a, b), f"{p.name} {k}: integer tensor differs"
                continue
            bar = ILL_CONDITIONED.get((p.name, k), REL_L2_BAR)
            r = _rel_l2(a, b)
            if bar == REL_L2_BAR and r > worst[0]:
                worst = (r, k)
            if r > bar:
                i = int((a.double() - b.double()).abs().argmax())
                raise AssertionError(
                    f"{p.name} {k}: rel L2 {r:.3e} > {bar:.0e}; worst flat index {i}: "
                    f"{a.flatten()[i].item()!r} vs committed {b.flatten()[i].item()!r}"
                )
        print(f"{p.name}: not byte-identical (another CPU); worst rel L2 {worst[0]:.2e} ({worst[1]})")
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
              "cond.input", "null.layers.1", "cond.x0", "null.x0", "band.window",
              "band.cond.layers.1", "band.null.x0", "band.cond.x0", "band.cfg.x0"):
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
    assert {"short.wave", "gcmvn.input", "gcmvn.output", "mel_banks"} <= fb
    rs = keys("resample.safetensors")
    assert all(
        f"sr{r}.{s}" in rs
        for r in (8000, 22050, 44100, 48000)
        for s in ("input", "output", "kernel", "kernel_rows", "width")
    )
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
            # float32 PyTorch vs its float64 rerun: 4.6e-6 at worst here (f40 mfa); 1.9e-5 on an
            # earlier set written on an AVX2 machine (f40 frame 21)
            assert (a.double() - b).abs().max() < 5e-5, f"{clip}.{k}"


def test_ddpm50_run():
    from safetensors.torch import load_file

    sa = load_file(str(FIXTURES / "samples.safetensors"))
    assert sa["ddpm50.seed"].tolist() == [10]
    assert sa["ddpm50.x0"].shape == (12, 129) and sa["ddpm50.motion"].shape == (12, 129)
    assert abs(float(sa["ddpm50.prosody"].norm()) - 1.0) < 1e-6
