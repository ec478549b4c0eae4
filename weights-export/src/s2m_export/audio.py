"""Audio front end (SPEC §1): WAV decode -> mono -> 16 kHz -> x32768 -> Kaldi fbank -> gcmvn.

WAV decoding uses the standard-library `wave` module + numpy (PCM 8/16/24/32-bit); torchaudio's
I/O is gone in 2.9+. Resampling and the fbank are torchaudio's, which are the references.
"""

from __future__ import annotations

import math
import struct
import wave
from pathlib import Path

import numpy as np
import torch
import torchaudio.compliance.kaldi as kaldi
import torchaudio.functional as taF

SAMPLE_RATE = 16000
WAVEFORM_SCALE = 32768.0
FRAME_LENGTH = 400
FRAME_SHIFT = 160


def read_wav(path: str | Path, channel: int | None = None) -> tuple[np.ndarray, int]:
    """Decode PCM WAV to float32 in [-1, 1]. Multi-channel: average channels (channel=None)
    or take one channel (channel=0 is SeamlessExpressive's choice). Returns (samples, rate)."""
    try:
        with wave.open(str(path), "rb") as w:
            nch, width, rate, nframes = (
                w.getnchannels(), w.getsampwidth(), w.getframerate(), w.getnframes()
            )
            raw = w.readframes(nframes)
    except (wave.Error, EOFError, RuntimeError, struct.error, OverflowError) as exc:
        # `wave` raises a bare RuntimeError for a chunk size that seeks past the end.
        raise ValueError(f"{path}: not a PCM WAV file ({type(exc).__name__}: {exc})") from exc
    if nch < 1 or rate < 1:
        raise ValueError(f"{path}: not a PCM WAV file ({nch} channels at {rate} Hz)")
    if len(raw) % (nch * width):
        raise ValueError(f"{path}: truncated PCM data ({len(raw)} bytes for {nch} channels of {width} bytes)")
    if width == 1:
        data = (np.frombuffer(raw, dtype=np.uint8).astype(np.float32) - 128.0) / 128.0
    elif width == 2:
        data = np.frombuffer(raw, dtype="<i2").astype(np.float32) / 32768.0
    elif width == 3:
        b = np.frombuffer(raw, dtype=np.uint8).reshape(-1, 3).astype(np.int32)
        v = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
        v = np.where(v >= 1 << 23, v - (1 << 24), v)
        data = v.astype(np.float32) / float(1 << 23)
    elif width == 4:
        data = (np.frombuffer(raw, dtype="<i4").astype(np.float64) / 2147483648.0).astype(np.float32)
    else:
        raise ValueError(f"{path}: unsupported sample width {width} bytes")
    data = data.reshape(-1, nch)
    if channel is None:
        mono = data.mean(axis=1, dtype=np.float32) if nch > 1 else data[:, 0]
    else:
        if not 0 <= channel < nch:
            raise ValueError(f"{path}: channel {channel} out of range (file has {nch})")
        mono = data[:, channel]
    return np.ascontiguousarray(mono, dtype=np.float32), rate


def read_any(path: str | Path) -> tuple[np.ndarray, int]:
    """Decode any audio file to mono float32 (channels averaged): PCM WAV through `read_wav`,
    everything else (OGG, FLAC, float WAV) through soundfile (a training dependency)."""
    try:
        return read_wav(path)
    except ValueError:
        pass
    import soundfile

    try:
        data, rate = soundfile.read(str(path), dtype="float32", always_2d=True)
    except (RuntimeError, soundfile.LibsndfileError) as exc:
        raise ValueError(f"{path}: cannot decode audio ({exc})") from exc
    return np.ascontiguousarray(data.mean(axis=1), dtype=np.float32), int(rate)


def write_wav(path: str | Path, samples: np.ndarray, rate: int) -> None:
    """16-bit PCM mono WAV (values clipped to [-1, 1), scaled by 32768)."""
    pcm = np.clip(np.round(np.asarray(samples, dtype=np.float64) * 32768.0), -32768, 32767)
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(pcm.astype("<i2").tobytes())


def resample(wav: torch.Tensor, sr: int, target: int = SAMPLE_RATE) -> torch.Tensor:
    """torchaudio.functional.resample with its defaults; identity when sr == target."""
    if sr == target:
        return wav
    return taF.resample(wav, sr, target)


def resample_kernel(sr: int, target: int = SAMPLE_RATE) -> tuple[torch.Tensor, int]:
    """The float32 polyphase kernel `resample` applies, [n, 2·width + o] for the reduced ratio
    o:n, and its width (torchaudio's own `_get_sinc_resample_kernel`, with resample's defaults)."""
    from torchaudio.functional.functional import _get_sinc_resample_kernel

    g = math.gcd(sr, target)
    kernel, width = _get_sinc_resample_kernel(sr, target, g, dtype=torch.float32)
    return kernel[:, 0, :], int(width)


def mel_banks() -> torch.Tensor:
    """torchaudio's float32 mel filter matrix [80, 256] for `fbank`'s options (20 Hz to Nyquist,
    512-point FFT at 16 kHz, no VTLN). Built with a float32 `torch.log`, so it depends on how
    the CPU's vectorised log rounds (see tests/fixtures/README.md)."""
    bins, _ = kaldi.get_mel_banks(80, 512, float(SAMPLE_RATE), 20.0, 0.0, 100.0, -500.0, 1.0)
    return bins


def num_frames(n: int) -> int:
    """snip_edges: 0 if n < 400 else 1 + (n - 400) // 160."""
    return 0 if n < FRAME_LENGTH else 1 + (n - FRAME_LENGTH) // FRAME_SHIFT


def fbank(wave_16k: torch.Tensor) -> torch.Tensor:
    """Kaldi fbank [F, 80] of a 1-D 16 kHz waveform in [-1, 1] (scaled by 32768 here), in the
    waveform's dtype (float64 input -> torchaudio's float64 path)."""
    if wave_16k.dim() != 1:
        raise ValueError(f"fbank wants a 1-D waveform, got {list(wave_16k.shape)}")
    if wave_16k.shape[0] < FRAME_LENGTH:
        raise ValueError(
            f"clip has {wave_16k.shape[0]} samples at 16 kHz; at least {FRAME_LENGTH} needed"
        )
    return kaldi.fbank(
        (wave_16k * WAVEFORM_SCALE).unsqueeze(0),
        num_mel_bins=80,
        dither=0.0,
        sample_frequency=float(SAMPLE_RATE),
    )


def gcmvn(fb: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    return (fb - mean) / std


def frontend(samples: np.ndarray | torch.Tensor, sr: int) -> torch.Tensor:
    """float32 mono samples at `sr` -> raw fbank [F, 80] (float32 path)."""
    wav = torch.as_tensor(samples, dtype=torch.float32)
    wav16 = resample(wav, sr)
    return fbank(wav16)


def resample_to_16k(samples: np.ndarray, sr: int) -> np.ndarray:
    """float32 mono numpy at `sr` -> float32 numpy at 16 kHz (torchaudio's resampler)."""
    wav = torch.as_tensor(np.ascontiguousarray(samples, dtype=np.float32))
    return resample(wav, sr).numpy().astype(np.float32, copy=False)
