"""The one record every loader returns."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import audio as audio_io

FPS = 30
SAMPLE_RATE = 16000


class DataError(ValueError):
    """A data file that cannot be used; the message names the file and the problem."""


@dataclass
class Clip:
    """One speech + motion clip.

    `audio`: float32 mono in [-1, 1] at 16 kHz. `motion`: float32 [T, 129] axis-angle radians at
    30 fps in SPEC §6 order (13 body joints, 15 left-hand, 15 right-hand, 3 values each).
    `speaker`, `name`: identifiers; `source`: the file the motion came from.
    """

    speaker: str
    name: str
    audio: np.ndarray
    motion: np.ndarray
    source: str

    @property
    def frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def seconds(self) -> float:
        return self.frames / FPS

    def audio_span(self, start: int, length: int) -> np.ndarray:
        """The 16 kHz samples of motion frames [start, start + length)."""
        a = start * SAMPLE_RATE // FPS
        b = (start + length) * SAMPLE_RATE // FPS
        return self.audio[a:b]


def check_motion(motion: np.ndarray, path: str) -> np.ndarray:
    if motion.ndim != 2 or motion.shape[1] != 129:
        raise DataError(f"{path}: motion has shape {list(motion.shape)}, expected [T, 129]")
    if motion.shape[0] < 1:
        raise DataError(f"{path}: no motion frames")
    if not np.isfinite(motion).all():
        bad = np.argwhere(~np.isfinite(motion))[0]
        raise DataError(f"{path}: non-finite motion value at frame {bad[0]}, column {bad[1]}")
    return np.ascontiguousarray(motion, dtype=np.float32)


# Largest resampling kernel (all phases, in coefficients) a loader lets torchaudio build: 2^24,
# as the Rust resampler's MAX_KERNEL_COEFFS. torchaudio's sinc kernel is [n, 2 width + o] for
# g = gcd(rate, 16000), o = rate/g, n = 16000/g: 22.05/44.1/48 kHz need < 300k coefficients,
# but a header damaged to 16001 Hz asks for 2.6e8 (several GiB of temporaries).
MAX_RESAMPLE_KERNEL = 1 << 24
MAX_SAMPLES_16K = 1 << 28  # the Rust resampler's MAX_OUTPUT_SAMPLES (about 4.7 h)


def resample_kernel_size(rate: int) -> int:
    g = math.gcd(rate, SAMPLE_RATE)
    o, n = rate // g, SAMPLE_RATE // g
    width = math.ceil(6 * o / (min(o, n) * 0.99))
    return n * (2 * width + o)


def to_16k(samples: np.ndarray, rate: int, path: str) -> np.ndarray:
    """Resample decoded WAV samples to 16 kHz (torchaudio), refusing a rate whose kernel would
    exceed MAX_RESAMPLE_KERNEL, or an output over MAX_SAMPLES_16K, before anything is
    allocated."""
    if rate <= 0:
        raise DataError(f"{path}: sample rate {rate} Hz")
    if len(samples) * SAMPLE_RATE // rate > MAX_SAMPLES_16K:
        raise DataError(f"{path}: {len(samples)} samples at {rate} Hz resample to more than "
                        f"{MAX_SAMPLES_16K} samples at 16 kHz")
    if rate != SAMPLE_RATE and resample_kernel_size(rate) > MAX_RESAMPLE_KERNEL:
        raise DataError(f"{path}: sample rate {rate} Hz needs a resampling kernel of "
                        f"{resample_kernel_size(rate)} coefficients (limit {MAX_RESAMPLE_KERNEL}); "
                        "convert the file to 16 kHz first")
    return audio_io.resample_to_16k(samples, rate)


def read_audio(path: str | Path) -> tuple[np.ndarray, int]:
    """Decode a loader's speech file to mono float32 and its rate (`audio.read_any`: integer
    PCM WAV through the standard library, exactly as before - int16 / 32768; float WAV
    (BEAT2's `wave16k/` is IEEE float32), FLAC and OGG through soundfile). Every failure is a
    DataError naming the file, as is a non-finite sample (a float WAV can hold NaN or inf)."""
    path = str(path)
    try:
        samples, rate = audio_io.read_any(path)
    except ImportError as exc:  # soundfile is a training extra; PCM WAV does not need it
        raise DataError(f"{path}: not integer PCM, and decoding it needs soundfile "
                        f"(pip install 's2m-export[train]'): {exc}") from exc
    except (OSError, ValueError, EOFError, RuntimeError) as exc:
        # RuntimeError: the standard `wave` module's answer to a corrupt chunk size.
        msg = str(exc) or f"damaged audio file ({type(exc).__name__})"
        raise DataError(msg if msg.startswith(path) else f"{path}: {msg}") from exc
    if not np.isfinite(samples).all():
        raise DataError(f"{path}: non-finite audio sample at index "
                        f"{int(np.argmax(~np.isfinite(samples)))}")
    return samples, rate


def load_audio_16k(path: str | Path, frames: int) -> np.ndarray:
    """A clip's speech: `read_audio`, resampled to 16 kHz (`to_16k`, torchaudio's resampler as
    the Rust side) and trimmed or padded to `frames` motion frames (`fit_audio`)."""
    samples, rate = read_audio(path)
    return fit_audio(to_16k(samples, rate, str(path)), frames, str(path))


def fit_audio(audio: np.ndarray, frames: int, path: str, tolerance_s: float = 0.5) -> np.ndarray:
    """Trim or zero-pad 16 kHz audio to exactly `frames` motion frames; a length mismatch over
    `tolerance_s` seconds is an error (the pair does not belong together)."""
    want = frames * SAMPLE_RATE // FPS
    have = len(audio)
    if abs(have - want) > tolerance_s * SAMPLE_RATE:
        raise DataError(
            f"{path}: audio is {have / SAMPLE_RATE:.2f} s but motion is {frames / FPS:.2f} s"
        )
    if have >= want:
        return np.ascontiguousarray(audio[:want], dtype=np.float32)
    return np.concatenate([audio, np.zeros(want - have, dtype=np.float32)])
