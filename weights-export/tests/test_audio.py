import wave

import numpy as np
import pytest
import torch

from s2m_export import audio


def test_num_frames():
    assert audio.num_frames(399) == 0 and audio.num_frames(400) == 1
    assert audio.num_frames(559) == 1 and audio.num_frames(560) == 2
    assert audio.num_frames(6400) == 38


def test_wav_roundtrip_and_stereo(tmp_path):
    x = (np.arange(-20, 20) / 32.0).astype(np.float32)
    p = tmp_path / "a.wav"
    audio.write_wav(p, x, 16000)
    y, sr = audio.read_wav(p)
    assert sr == 16000 and np.array_equal(y, x)
    pcm = np.stack([np.full(10, 1000, "<i2"), np.full(10, -3000, "<i2")], axis=1)
    q = tmp_path / "s.wav"
    with wave.open(str(q), "wb") as w:
        w.setnchannels(2)
        w.setsampwidth(2)
        w.setframerate(8000)
        w.writeframes(pcm.tobytes())
    m, _ = audio.read_wav(q)
    # exact: the average of two int16 values / 32768 is representable in float32 (rtol=atol=0)
    np.testing.assert_allclose(m, (1000 - 3000) / 2 / 32768.0, rtol=0, atol=0)
    c0, _ = audio.read_wav(q, channel=0)
    np.testing.assert_allclose(c0, 1000 / 32768.0, rtol=0, atol=0)
    with pytest.raises(ValueError, match="channel"):
        audio.read_wav(q, channel=2)
    bad = tmp_path / "bad.wav"
    bad.write_bytes(b"not a wav")
    with pytest.raises(ValueError, match="not a PCM WAV"):
        audio.read_wav(bad)


def test_fbank_rejects_short_and_floor():
    with pytest.raises(ValueError, match="at least 400"):
        audio.fbank(torch.zeros(399))
    fb = audio.fbank(torch.zeros(400).double())
    assert fb.shape == (1, 80)
    floor = float(np.log(np.float64(np.float32(1.1920929e-07))))
    assert torch.allclose(fb, torch.full((1, 80), floor, dtype=torch.float64))


def test_resample_identity_and_length():
    x = torch.randn(1001)
    assert audio.resample(x, 16000) is x
    assert audio.resample(x, 22050).shape[0] == (1001 * 16000 + 22050 - 1) // 22050


def test_read_wav_turns_every_corruption_into_a_value_error_naming_the_file(tmp_path):
    """2000 corrupted copies (bytes of the first 64 changed, some truncated): every failure is
    a ValueError naming the file, never wave's bare RuntimeError or a numpy reshape error."""
    import random

    good = tmp_path / "good.wav"
    audio.write_wav(good, (0.3 * np.sin(np.arange(1600) * 0.1)).astype(np.float32), 16000)
    data = good.read_bytes()
    rng = random.Random(0)
    bad = tmp_path / "bad.wav"
    failures = 0
    for _ in range(2000):
        b = bytearray(data)
        for _ in range(rng.randint(1, 4)):
            b[rng.randint(0, 63)] = rng.randint(0, 255)
        if rng.random() < 0.3:
            b = b[:rng.randint(0, len(b))]
        bad.write_bytes(bytes(b))
        try:
            x, rate = audio.read_wav(bad)
        except ValueError as e:
            failures += 1
            assert str(bad) in str(e)
        else:
            assert rate > 0 and x.dtype == np.float32 and np.isfinite(x).all()
    assert failures > 100
