"""The bundled model's claims are tied to the file that ships and re-checked on it.

- `weights-export/results/demo/metrics.json` and `timing.json` name the weights they measured
  (`model_weights_sha256`, `export.weights_digest`: tensors and config, not the provenance
  that `finalize` stamps in); the shipped file must be those weights.
- The shipped model, run through the s2m binary as a user runs it (its default sampler and
  windows, the bundled model), on assets/hello.wav and on a validation clip's speech from
  ../shared/data: the headline numbers stay within the bounds below, so a regression in the
  model, the sampler or the windowing fails here.
"""

import json
import subprocess

import numpy as np
import pytest

from conftest import ROOT, need, need_talkshow
from s2m_export import audio
from s2m_export.data import talkshow
from s2m_export.evaluate import metrics as M
from s2m_export.export import weights_digest
from test_train import TIMEOUT, _cli_binary

SHIPPED = ROOT / "assets" / "models" / "s2m-demo.safetensors"
RESULTS = ROOT / "weights-export" / "results" / "demo"
VAL_CLIP = ("conan", "115563-00_01_35-00_01_45")  # a validation clip (held out of training)
SEEDS = (0, 1, 2)

# Bounds: regression guards on the model that ships now (the global-vector-only demo model),
# measured through the debug binary with these seeds on 2026-12-25 (worst snap 11.5x on the
# validation clip, 19.3x on hello.wav; timing gap +0.004 / +0.115 / +0.018; speed ratios
# 0.38-1.39). The frame-conditioning issue's bars (snap <= 8x, validation gap >= +0.10) are NOT
# met by it (weights-export/RESULTS.md); tighten these when a model that meets them ships.
MAX_SNAP_VAL = 15.0  # worst one-frame jump / local median, every run (real clips: <= 5.9)
MAX_SNAP_HELLO = 25.0
MIN_TIMING_GAP = 0.0  # the validation clip's gap (mean of the seeds) must be positive
SPEED_RATIO = (0.25, 4.0)  # speed, generated / real, within 4x (the bar)


SAMPLER = ROOT / "weights-export" / "results" / "sampler"
SAMPLERS = ("ddpm1000", "ddim10", "ddim20", "ddim50", "ddim100")


def test_results_name_the_shipped_weights():
    digest = weights_digest(SHIPPED)
    for name in ("metrics.json", "timing.json"):
        res = json.loads((RESULTS / name).read_text())
        assert res.get("model_weights_sha256") == digest, (
            f"{name} measured weights {res.get('model_weights_sha256')}, the shipped file has "
            f"{digest}: re-run scripts/evaluate-demo.sh")
    # The sampler choice (README "Choosing the sampler") was measured on these weights too.
    for s in SAMPLERS:
        res = json.loads((SAMPLER / f"{s}.json").read_text())
        assert res.get("model_weights_sha256") == digest, (
            f"results/sampler/{s}.json measured weights {res.get('model_weights_sha256')}, the "
            f"shipped file has {digest}: re-run scripts/sampler-table.sh")
    assert f"weights sha256 `{digest}`" in (SAMPLER / "sampler.md").read_text()


def test_readme_states_the_measured_numbers():
    """Every number README.md states about the shipped model is the one in the results files
    above (formatted as the README writes it), so a re-measurement that moves one fails here
    until the README says the new value."""
    readme = " ".join((ROOT / "README.md").read_text().split())
    res = json.loads((RESULTS / "metrics.json").read_text())
    t = json.loads((RESULTS / "timing.json").read_text())["summary"]
    v = list(res["validation"].values())
    hands = [r["generated"]["hands"]["speed"] / r["real"]["hands"]["speed"] for r in v]
    jitter = max(r["generated"][p]["jitter"] / r["real"][p]["jitter"] for r in v
                 for p in ("body", "hands"))
    u = res["unseen"]
    claims = [
        f"{min(hands):.2f}–{max(hands):.2f}× the real speakers' speed",
        f"within {jitter:.2f}× their jitter",
        f"{u['excited']['hands']['speed']:.3f} against {u['calm']['hands']['speed']:.3f} rad/s",
        f"timing gap {t['timing_gap_validation_min']:.3f} on the validation clips and "
        f"{t['timing_gap_speech']:.3f} on real recordings of other speakers",
        f"up to {t['worst_snap']:.1f}× the local median; real motion ≤ {t['real_worst_snap']:.1f}×",
    ]
    missing = [c for c in claims if c not in readme]
    assert not missing, f"README.md does not state the measured numbers: {missing}"


def _generate(exe, wav, out, seed) -> np.ndarray:
    r = subprocess.run([str(exe), "generate", str(wav), "-o", str(out), "--seed", str(seed),
                        "--device", "cpu", "--quiet"],
                       capture_output=True, text=True, timeout=TIMEOUT, check=False)
    assert r.returncode == 0, r.stderr
    return np.load(out)


@pytest.fixture(scope="module")
def exe():
    found = _cli_binary()
    need(found is not None, "no s2m binary (cargo build -p s2m-cli)", env="S2M_REQUIRE_CLI")
    return found


def test_shipped_model_headlines_on_a_validation_clip(exe, tmp_path):
    root = need_talkshow()
    clip = next(c for c in talkshow.load_dir(root) if (c.speaker, c.name) == VAL_CLIP)
    wav = tmp_path / "val.wav"
    audio.write_wav(wav, clip.audio, 16000)
    gaps, snaps = [], []
    for seed in SEEDS:
        m = _generate(exe, wav, tmp_path / "m.npy", seed)
        assert m.shape == (clip.frames, 129)
        rng = np.random.default_rng(seed)
        shuf = tmp_path / "shuffled.wav"
        audio.write_wav(shuf, M.shuffle_chunks(clip.audio, rng), 16000)
        ms = _generate(exe, shuf, tmp_path / "ms.npy", seed)
        gaps.append(M.timing_r(clip.audio, m) - M.timing_r(clip.audio, ms))
        snaps += [M.snap_ratio(m), M.snap_ratio(ms)]
        for part in ("body", "hands"):
            ratio = M.part_stats(m)[part]["speed"] / M.part_stats(clip.motion)[part]["speed"]
            assert SPEED_RATIO[0] <= ratio <= SPEED_RATIO[1], f"seed {seed} {part} speed {ratio:.2f}x real"
    assert max(snaps) <= MAX_SNAP_VAL, f"worst snap {max(snaps):.1f}x (all: {np.round(snaps, 1)})"
    assert np.mean(gaps) > MIN_TIMING_GAP, f"timing gap {np.mean(gaps):+.3f} (seeds: {np.round(gaps, 3)})"


def test_shipped_model_on_hello_wav(exe, tmp_path):
    clips = [c for c in talkshow.load_dir(need_talkshow()) if c.seconds >= 5]
    speeds = {"body": [], "hands": []}
    for seed in SEEDS:
        m = _generate(exe, ROOT / "assets" / "hello.wav", tmp_path / "h.npy", seed)
        assert M.snap_ratio(m) <= MAX_SNAP_HELLO, f"seed {seed}: worst snap {M.snap_ratio(m):.1f}x"
        for part in speeds:
            speeds[part].append(M.part_stats(m)[part]["speed"])
    # The mean over the seeds (one of the three draws is nearly still with the shipped model).
    for part, s in speeds.items():
        real = [M.part_stats(c.motion)[part]["speed"] for c in clips]
        assert min(real) * SPEED_RATIO[0] <= np.mean(s) <= max(real) * SPEED_RATIO[1], (
            f"{part} speed {np.round(s, 3)} outside 4x the real clips' {min(real):.3f}.."
            f"{max(real):.3f}")
