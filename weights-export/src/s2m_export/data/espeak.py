"""Synthetic speech with espeak-ng (Debian package `espeak-ng`) for pretraining the prosody
encoder: many voices, speaking rates, pitches, loudness levels and pauses, each utterance
labelled with the settings that made it.

Sentences are drawn from a fixed word list with a seeded generator, so a corpus is a pure
function of its seed and size.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import audio as audio_io
from .clip import DataError

LANGS = ["en-us", "en-gb", "en-gb-scotland", "en-gb-x-rp", "en-029", "en-us-nyc",
         "en-gb-x-gbclan", "en-gb-x-gbcwmd"]
VARIANTS = ["m1", "m2", "m3", "m4", "m5", "m6", "m7", "f1", "f2", "f3", "f4", "f5",
            "croak", "klatt", "klatt2", "whisper"]
# The voices `evaluate` renders its unseen calm and excited speech in: the denoiser's training
# never uses them (`matched_utterance`), so that speech stays unheard.
EVAL_VOICES = ["en-us+m3", "en-gb+f2", "en-us-nyc+m7"]
# espeak-ng setting ranges: random_utterance draws from them (upper bounds exclusive), and
# matched_utterance maps its quantiles 0..1 onto them.
RATE, PITCH, AMPLITUDE, GAP_MAX = (90, 270), (5, 95), (30, 200), 8

_WORDS = """
the a this that we you they people time year way day thing man world life hand part child eye
woman place work week case point number group problem fact really actually never always maybe
just very so well right now here there today tomorrow yesterday because although when if while
think know want tell say make take come give look find use feel try leave call need become
good new first last long great little own other old big high different small large next early
young important few public bad same able money story music science history water food house
city country school family night morning question answer idea reason power change game show
listen believe remember understand imagine happen begin continue learn play run move live
incredible terrible wonderful amazing ridiculous absolutely seriously honestly clearly
""".split()


@dataclass
class Utterance:
    text: str
    lang: str
    variant: str
    rate: int  # words per minute (espeak -s)
    pitch: int  # 0..99 (espeak -p)
    amplitude: int  # 0..200 (espeak -a)
    gap: int  # extra pause between words, 10 ms units (espeak -g)

    @property
    def voice(self) -> str:
        return f"{self.lang}+{self.variant}"


def espeak_binary() -> str:
    exe = shutil.which("espeak-ng")
    if exe is None:
        raise DataError("espeak-ng not found: install the Debian package `espeak-ng` "
                        "(scripts/test.sh and scripts/train-demo.sh do)")
    return exe


def sentence(rng: np.random.Generator, words: int) -> str:
    ws = [_WORDS[i] for i in rng.integers(0, len(_WORDS), words)]
    out, i = [], 0
    while i < len(ws):
        n = int(rng.integers(4, 10))
        chunk = ws[i:i + n]
        out.append(" ".join(chunk).capitalize() + (rng.choice([".", "!", "?", ","])))
        i += n
    return " ".join(out)


def random_utterance(rng: np.random.Generator) -> Utterance:
    """A random voice, rate, pitch, loudness, word gap and sentence."""
    words = int(rng.integers(6, 16))
    return Utterance(
        text=sentence(rng, words),
        lang=str(rng.choice(LANGS)),
        variant=str(rng.choice(VARIANTS)),
        rate=int(rng.integers(*RATE)),
        pitch=int(rng.integers(*PITCH)),
        amplitude=int(rng.integers(*AMPLITUDE)),
        gap=int(rng.choice([0, 0, 0, 1, 2, 4, 8, 15])),
    )


def matched_utterance(rng: np.random.Generator, q_pitch: float, q_loud: float, q_pace: float,
                      seconds: float, jitter: float = 0.1) -> Utterance:
    """A synthetic stand-in for a span of real speech whose prosody sits at the given
    within-speaker quantiles (0..1): its F0 (-> espeak pitch), its loudness (-> amplitude) and
    its pace (-> rate up, word gaps down), each moved by U(-jitter, jitter), in a random voice
    other than EVAL_VOICES, with enough random words to fill `seconds` at that rate."""
    def q(x: float) -> float:
        return float(np.clip(x + rng.uniform(-jitter, jitter), 0.0, 1.0))

    qp, ql, qr = q(q_pitch), q(q_loud), q(q_pace)
    while True:
        lang, variant = str(rng.choice(LANGS)), str(rng.choice(VARIANTS))
        if f"{lang}+{variant}" not in EVAL_VOICES:
            break
    rate = int(round(RATE[0] + qr * (RATE[1] - RATE[0])))
    return Utterance(
        text=sentence(rng, max(3, int(np.ceil(1.3 * seconds * rate / 60)) + 2)),
        lang=lang, variant=variant, rate=rate,
        pitch=int(round(PITCH[0] + qp * (PITCH[1] - PITCH[0]))),
        amplitude=int(round(AMPLITUDE[0] + ql * (AMPLITUDE[1] - AMPLITUDE[0]))),
        gap=int(round(GAP_MAX * (1.0 - qr))),
    )


def synthesize(u: Utterance) -> np.ndarray:
    """Render one utterance; returns float32 mono at 16 kHz."""
    exe = espeak_binary()
    with tempfile.TemporaryDirectory() as tmp:
        wav = Path(tmp) / "u.wav"
        cmd = [exe, "-v", u.voice, "-s", str(u.rate), "-p", str(u.pitch), "-a", str(u.amplitude),
               "-g", str(u.gap), "-w", str(wav), u.text]
        r = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if r.returncode != 0 or not wav.exists():
            raise DataError(f"espeak-ng failed for voice {u.voice}: {r.stderr.strip()}")
        samples, rate = audio_io.read_wav(wav)
    return audio_io.resample_to_16k(samples, rate)


def corpus(n: int, seed: int) -> list[tuple[Utterance, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        u = random_utterance(rng)
        out.append((u, synthesize(u)))
    return out

