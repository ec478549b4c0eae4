"""Train the MDM denoiser (SPEC §5), single process or DDP under `torchrun`.

One loop, top to bottom (nanoGPT-style): config dataclass -> data (clips, split, windows,
frozen-encoder embeddings, normalisation) -> model -> AdamW + EMA -> steps -> checkpoints ->
export. The diffusion maths (`diffusion.q_sample`, the loss terms) stays out of the model.

- x0 = (motion - mean) / std with the training split's statistics, mirrored copies included
  under `--mirror` (`normalisation_stats`; stored in the export).
- t ~ U[0, T); x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) eps; the model predicts x0.
- loss = mean((x0_hat - x0)^2) + lambda_vel * mean((dx0_hat - dx0)^2), dx[n] = x[n+1] - x[n].
- condition dropout: the prosody vector is zeroed per sample with `cfg.diffusion.cond_drop_prob`
  (0.1), so the model also learns the null condition CFG needs.
- AdamW with a linear warm-up, then a constant learning rate or (`--lr-schedule cosine`) a half
  cosine down to `--lr-min` at the last step (`learning_rate`); `--min-clip-frames` leaves short
  training clips out (`training_clips`). Both were tried for the demo and are off in every
  preset (weights-export/README.md "Tried and not adopted").
- Windows come in length buckets; every batch is one bucket (no padding, no mask), with
  `tokens // length` windows, so the model sees every length it will be asked to generate.
- `--mirror` adds left/right-mirrored copies of every training window (axis-angle (x, y, z)
  -> (x, -y, -z) with left and right joints swapped), doubling the data.
- `--speed 0.8,1.25` adds speed-perturbed copies: for factor r, a window of round(L r) frames
  is retimed to L frames (motion linearly interpolated, audio resampled from 16000 r Hz to
  16 kHz, so speech gets faster and higher together with the gestures, as in a video played at
  r times its speed). One prosody vector per window only carries style; this gives the
  denoiser examples where faster, higher speech goes with faster motion.
- `--gain -10,10` embeds every window's audio also at each gain (dB, clipped to [-1, 1]); each
  sample draws one of the window's prosody vectors, with the same motion, so the denoiser sees
  louder and quieter renditions of every training voice.
- `--t-low-frac 0.3` draws that fraction of the timesteps from [0, t_low_max) instead of
  [0, T), for more low-noise examples.
  Both were tried on the demo data and are off in every preset (weights-export/README.md "The
  demo model", "Tried and not adopted").
- `--synth-voices K`: each window also gets K prosody vectors of espeak-ng stand-ins
  (`synthetic_spans`): random words in a random voice (never one `evaluate` uses), with pitch,
  loudness and pace at the window's within-speaker quantiles of measured F0, loudness and pace
  (`prosody_quantiles`), so synthetic voices of every style lie inside the training
  conditions. Tried on the demo model, off in every preset (the same README section).
- `--aug-scale`, `--aug-offset`, `--aug-splice`: on-the-fly augmentation of every batch
  (`augment`: amplitude, posture offset and drift, splices of two windows), so there is no
  finite set of windows to memorise. Tried on the demo model, off in every preset (the same
  README section).
- DDP: `torchrun --nproc-per-node N -m s2m_export train ...`; gloo on CPU, NCCL on CUDA;
  each rank draws its own batches (seed + rank); rank 0 logs, checkpoints and exports.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from .. import audio as audio_io
from ..audio import SAMPLE_RATE
from ..config import DenoiserConfig, ModelConfig, frame_feature_dim, preset
from .. import frame_features as ff
from ..data.clip import Clip
from ..data import espeak, features
from ..data import windows as win
from ..diffusion import Schedule, q_sample
from ..mdm import MDM
from .progress import Progress

# Left/right mirror of the 43 joints (SPEC §6 order): collars, shoulders, elbows, wrists and
# the two hands swap; spine, neck and head map to themselves.
_BODY_MIRROR = [0, 1, 2, 3, 5, 4, 6, 8, 7, 10, 9, 12, 11]
JOINT_MIRROR = _BODY_MIRROR + list(range(28, 43)) + list(range(13, 28))


def mirror(motion: np.ndarray) -> np.ndarray:
    """Reflect [T, 129] axis-angle motion through the body's sagittal plane."""
    m = motion.reshape(motion.shape[0], 43, 3)[:, JOINT_MIRROR].copy()
    m[:, :, 1:] *= -1
    return m.reshape(motion.shape[0], 129)


@dataclass
class TrainConfig:
    """Flat training config; every field is a `--flag` (underscores as dashes)."""

    model_preset: str = "demo"  # denoiser/encoder sizes: tiny, demo, paper
    latent_dim: int = 0  # 0: the preset's
    num_layers: int = 0
    ff_size: int = 0
    num_heads: int = 0
    dropout: float = -1.0  # < 0: the preset's (paper 0.1)
    attn_dropout: float = -1.0  # dropout on the attention weights; < 0: the same as dropout
    attn_window: int = -1  # banded self-attention, ± frames (0: full, as MDM); < 0: the preset's
    lengths: str = "45,90,150,240,300"  # window lengths (frames) of the buckets
    stride: int = 5  # window stride (frames)
    tokens: int = 5760  # frames per batch (batch = tokens // length); paper: 64 x 300
    steps: int = 10000
    lr: float = 1e-4
    warmup: int = 200
    lr_schedule: str = "constant"  # after warm-up: "constant", or "cosine" down to lr_min
    lr_min: float = 0.0
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    lambda_vel: float = 0.5
    cond_drop_prob: float = 0.1
    ema: float = 0.999
    mirror: bool = False
    speed: str = ""  # speed perturbation factors, e.g. "0.8,1.25" ("" or "1": none)
    gain: str = ""  # extra prosody vectors per window from the audio at these gains (dB)
    t_low_frac: float = 0.0  # fraction of samples whose t is drawn from [0, t_low_max)
    t_low_max: int = 100
    min_clip_frames: int = 0  # training clips shorter than this are left out
    aug_scale: float = 0.0  # each window's motion scaled about its mean by exp(U(-a, a))
    aug_offset: float = 0.0  # std (normalised units) of a random per-value offset and drift
    aug_splice: float = 0.0  # probability that a window is spliced with another of its batch
    cond_noise: float = 0.0  # std of the noise added to each prosody vector (then renormalised)
    synth_voices: int = 0  # prosody-matched espeak-ng stand-ins per window (extra vectors)
    hand_weight: float = 1.0  # loss weight of the hand values relative to the body's
    frame_features: str = ""  # frame-level speech conditioning: "", "energy", "mfa+energy"
    pos_offset: int = 0  # frames' pe rows start at 1 + U{0..pos_offset} (0: at 1, as MDM)
    seed: int = 0
    checkpoint_every: int = 1000
    max_minutes: float = 0.0  # stop early after this much wall time (0: no limit)
    log_every: int = 50


PRESETS = {
    # The paper's hyper-parameters (SPEC §5): batch 64 of ~10 s clips, lr 1e-4, 500k steps.
    "paper": dict(model_preset="paper", lengths="300", tokens=64 * 300, steps=500_000, lr=1e-4,
                  warmup=0, lambda_vel=0.5, ema=0.9999, checkpoint_every=10_000),
    # Small enough for 2 CPU cores in about an hour (the bundled demo model).
    "cpu-demo": dict(model_preset="demo", latent_dim=128, num_layers=4, ff_size=256,
                     num_heads=4, dropout=0.05, lengths="45,90,150,240,300", tokens=2880,
                     steps=6000, lr=1e-3, warmup=200, lambda_vel=0.5, ema=0.998, mirror=True,
                     checkpoint_every=500),
    # A few seconds: CI's end-to-end check.
    "toy": dict(model_preset="tiny", lengths="16,32", stride=8, tokens=128, steps=4, lr=1e-3,
                warmup=0, ema=0.9, checkpoint_every=2, log_every=1),
}


def denoiser_config(tc: TrainConfig, prosody_dim: int, max_frames: int,
                    mfa_channels: int = 0) -> DenoiserConfig:
    d = copy.deepcopy(preset(tc.model_preset).denoiser)
    for k in ("latent_dim", "num_layers", "ff_size", "num_heads"):
        v = getattr(tc, k)
        if v:
            setattr(d, k, v)
    if tc.dropout >= 0:
        d.dropout = tc.dropout
    if tc.attn_window >= 0:
        d.attn_window = tc.attn_window
    d.prosody_dim = prosody_dim
    d.frame_features = tc.frame_features
    d.frame_dim = frame_feature_dim(tc.frame_features, mfa_channels)
    d.max_len = max(d.max_len, max_frames + 1 + tc.pos_offset)
    return d


@dataclass
class Prepared:
    """Everything the loop needs, computed once: per bucket the normalised windows
    [n, L, 129], their frozen-encoder embeddings [n, K, E] (K = 1 + the `--gain` count +
    `--synth-voices`: the audio as recorded, then at each gain, then the synthetic
    stand-ins; each sample draws one of its window's K vectors) and their frame features
    [n, L, frame_dim] of the audio as recorded (frame_dim 0 without `--frame-features`)."""

    buckets: dict[int, tuple[torch.Tensor, torch.Tensor, torch.Tensor]]
    motion_mean: np.ndarray
    motion_std: np.ndarray
    n_windows: int


@torch.no_grad()
def embed(encoder: nn.Module, g_mean: torch.Tensor, g_std: torch.Tensor,
          a16: np.ndarray) -> torch.Tensor:
    fb = audio_io.fbank(torch.from_numpy(np.ascontiguousarray(a16, dtype=np.float32)))
    return encoder(((fb - g_mean) / g_std).unsqueeze(0))[0]


def gains_db(spec: str) -> list[float]:
    """Parse `--gain`: 0 dB (the audio as recorded) first, then each gain once."""
    out = [0.0]
    for part in filter(None, (x.strip() for x in spec.split(","))):
        g = float(part)
        if not -30.0 <= g <= 30.0:
            raise ValueError(f"--gain {g} dB outside [-30, 30]")
        if g not in out:
            out.append(g)
    return out


def speed_factors(spec: str) -> list[float]:
    """Parse `--speed`: 1.0 (the data as recorded) first, then each factor once."""
    out = [1.0]
    for part in filter(None, (x.strip() for x in spec.split(","))):
        r = float(part)
        if not 0.5 <= r <= 2.0:
            raise ValueError(f"--speed factor {r} outside [0.5, 2]")
        if round(r * 1000) not in [round(x * 1000) for x in out]:
            out.append(r)
    return out


def retime(motion: np.ndarray, length: int) -> np.ndarray:
    """Linearly resample [S, 129] motion to `length` frames (same first and last frame)."""
    src = np.linspace(0.0, motion.shape[0] - 1, length)
    i0 = np.floor(src).astype(np.int64)
    i1 = np.minimum(i0 + 1, motion.shape[0] - 1)
    w = (src - i0)[:, None]
    return ((1 - w) * motion[i0] + w * motion[i1]).astype(np.float32)


def perturbed_audio(a16: np.ndarray, r: float) -> np.ndarray:
    """Play 16 kHz audio r times faster: treat it as sampled at 16000 r Hz, resample."""
    if r == 1.0:
        return a16
    src_rate = int(round(SAMPLE_RATE * r))
    wav = torch.from_numpy(np.ascontiguousarray(a16, dtype=np.float32))
    return audio_io.resample(wav, src_rate, SAMPLE_RATE).numpy()


def prosody_quantiles(spans: list[np.ndarray], speakers: list[str]) -> np.ndarray:
    """[n, 3] within-speaker quantiles (0..1, by rank) of each span's measured prosody: log-F0
    mean, loudness (mean dB of the speech frames) and pace (voiced fraction less pause
    fraction). A speaker with one span gets 0.5."""
    s = np.stack([features.summary(features.energy_db(a), features.f0(a)) for a in spans])
    names = features.SUMMARY_NAMES
    cols = np.stack([s[:, names.index("log_f0_mean")], s[:, names.index("energy_db_mean")],
                     s[:, names.index("voiced_frac")] - s[:, names.index("pause_frac")]], 1)
    out = np.full(cols.shape, 0.5, dtype=np.float64)
    spk = np.array(speakers)
    for sp in set(speakers):
        idx = np.flatnonzero(spk == sp)
        if len(idx) > 1:
            ranks = cols[idx].argsort(0).argsort(0)
            out[idx] = ranks / (len(idx) - 1)
    return out


def synthetic_spans(spans: list[np.ndarray], speakers: list[str], k: int,
                    rng: np.random.Generator) -> list[list[np.ndarray]]:
    """`--synth-voices K`: for each real span, K espeak-ng renditions of random words whose
    settings sit at the span's within-speaker prosody quantiles (`espeak.matched_utterance`),
    cut or zero-padded to the span's length."""
    q = prosody_quantiles(spans, speakers)
    out = []
    for a, (qp, ql, qr) in zip(spans, q):
        row = []
        for _ in range(k):
            u = espeak.matched_utterance(rng, qp, ql, qr, len(a) / SAMPLE_RATE)
            s = espeak.synthesize(u)[:len(a)]
            row.append(np.pad(s, (0, len(a) - len(s))))
        out.append(row)
    return out


def normalisation_stats(train: list[Clip], tc: TrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """The motion mean and std (`win.motion_stats`) over the poses the denoiser trains on:
    every frame of the training clips and, with `--mirror`, every frame of their mirrored
    copies (so left and right statistics mirror each other and the spine's y/z means are 0,
    as in the training data). Each frame counts once, however many windows hold it; `--speed`
    copies (the same poses, retimed) add nothing."""
    motions = [c.motion for c in train]
    if tc.mirror:
        motions += [mirror(m) for m in motions]
    return win.motion_stats(motions)


def prepare(train: list[Clip], encoder: nn.Module, g_mean: torch.Tensor, g_std: torch.Tensor,
            tc: TrainConfig, log=print,
            stats: tuple[np.ndarray, np.ndarray] | None = None) -> Prepared:
    """The training windows, normalised by `stats` (mean, std) when given (`train --init`:
    the init model's), else by `normalisation_stats` of `train`."""
    mean, std = stats if stats is not None else normalisation_stats(train, tc)
    lengths = [int(x) for x in tc.lengths.split(",")]
    factors = speed_factors(tc.speed)
    gains = gains_db(tc.gain)
    rng = np.random.default_rng(tc.seed)
    buckets = {}
    total = 0
    t0 = time.time()
    for length in lengths:
        ms, spans, speakers = [], [], []
        for r in factors:
            src_len = int(round(length * r))
            for w in win.windows(train, src_len, tc.stride):
                c = train[w.clip]
                m = c.motion[w.start:w.start + src_len]
                a = c.audio_span(w.start, src_len)
                if r != 1.0:
                    m, a = retime(m, length), perturbed_audio(a, r)
                ms.append(m)
                spans.append(a)
                speakers.append(c.speaker)
        if not ms:  # every clip is shorter than this length
            continue
        synth = synthetic_spans(spans, speakers, tc.synth_voices, rng) if tc.synth_voices \
            else [[] for _ in spans]
        xs, es, fs = [], [], []
        for m, a, extra in zip(ms, spans, synth):
            e0, mfa = ff.encode(encoder, g_mean, g_std, a)
            e = torch.stack([e0] + [embed(encoder, g_mean, g_std, np.clip(a * 10 ** (g / 20), -1, 1))
                                    for g in gains[1:]]
                            + [embed(encoder, g_mean, g_std, s) for s in extra])
            f = (ff.features(tc.frame_features, a, length, mfa) if tc.frame_features
                 else np.zeros((length, 0), dtype=np.float32))
            variants = [m, mirror(m)] if tc.mirror else [m]
            for v in variants:
                xs.append((v - mean) / std)
                es.append(e)
                fs.append(f)
        buckets[length] = (torch.from_numpy(np.stack(xs)).float(), torch.stack(es).float(),
                           torch.from_numpy(np.stack(fs)).float())
        total += len(xs)
        log(f"  bucket {length:4d} frames: {len(xs)} windows ({time.time() - t0:.0f} s)")
    if not buckets:
        raise ValueError(f"no training windows: every clip is shorter than {min(lengths)} frames")
    return Prepared(buckets, mean, std, total)


def learning_rate(tc: TrainConfig, step: int) -> float:
    """The learning rate of step `step` (0-based): linear warm-up over `tc.warmup` steps, then
    constant, or a half cosine from `tc.lr` at the end of warm-up to `tc.lr_min` at `tc.steps`."""
    if tc.lr_schedule not in ("constant", "cosine"):  # checked at step 0, not after warm-up
        raise ValueError(f"unknown --lr-schedule {tc.lr_schedule!r} (constant, cosine)")
    if step < tc.warmup:
        return tc.lr * (step + 1) / tc.warmup
    if tc.lr_schedule == "constant":
        return tc.lr
    p = min(1.0, (step - tc.warmup) / max(1, tc.steps - tc.warmup))
    return float(tc.lr_min + (tc.lr - tc.lr_min) * 0.5 * (1.0 + np.cos(np.pi * p)))


def training_clips(train: list[Clip], tc: TrainConfig, log=print) -> list[Clip]:
    """The training split less the clips shorter than `tc.min_clip_frames`."""
    kept = []
    for c in train:
        if c.frames >= tc.min_clip_frames:
            kept.append(c)
        else:
            log(f"  left out {c.speaker}/{c.name}: {c.frames} frames < --min-clip-frames "
                f"{tc.min_clip_frames}")
    if not kept:
        raise ValueError(f"--min-clip-frames {tc.min_clip_frames} leaves no training clip")
    return kept


def set_attn_dropout(model: MDM, p: float) -> None:
    """`--attn-dropout`: the attention weights' dropout on its own (p < 0: leave it at the
    model's dropout). A training setting only: eval mode has no dropout, and the weights and
    their keys are the same. On CPU a non-zero p costs a [batch x heads, L, L] mask per layer
    and PyTorch's unfused attention (cpu-demo: 0.39 s a step, 0.26 s with p = 0)."""
    if p < 0:
        return
    for layer in model.seqTransEncoder.layers:
        layer.self_attn.dropout = p


def _mean(sq: torch.Tensor, w: torch.Tensor | None) -> torch.Tensor:
    """The mean of squared errors [..., F]; with per-feature weights w [F], their weighted
    mean (normalised by the mean weight, so uniform weights give the plain mean)."""
    return sq.mean() if w is None else (sq * w).mean() / w.mean()


def velocity_loss(pred: torch.Tensor, target: torch.Tensor, w: torch.Tensor | None = None
                  ) -> torch.Tensor:
    return _mean((torch.diff(pred, dim=1) - torch.diff(target, dim=1)).pow(2), w)


SPLICE_FADE = 6  # frames of the cross-fade at a splice


def augment(x0: torch.Tensor, tc: TrainConfig, gen: torch.Generator,
            frames: torch.Tensor | None = None) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """On-the-fly augmentation of a batch of normalised windows [B, L, F], drawn afresh every
    step so the training set has no finite list of windows a denoiser could memorise:
    - `aug_scale` a: each window's motion about its own temporal mean times exp(U(-a, a));
    - `aug_offset` s: plus c + d * (n / L - 1/2) per value, c and d ~ N(0, s^2) (a posture
      shift and a slow drift);
    - `aug_splice` p: with probability p, frames from a random cut on (the middle half of the
      window) come from the next window of the batch, shifted to meet the first part (a
      SPLICE_FADE-frame cross-fade of the offset), so the motion goes on from where it was;
      the prosody vector stays the first window's; frame features (when given) switch to the
      other window's at the cut, as its speech does.
    Identity when all three are 0. With `frames` [B, L, frame_dim], returns (x, frames)."""
    b, n, f = x0.shape
    dev = x0.device
    x = x0
    if tc.aug_splice > 0 and b > 1 and n >= 4 * SPLICE_FADE:
        other = torch.roll(x, 1, dims=0)
        cut = torch.randint(n // 4, 3 * n // 4, (b,), generator=gen).to(dev)
        frame = torch.arange(n, device=dev).unsqueeze(0)  # [1, L]
        after = (frame >= cut.unsqueeze(1)).float().unsqueeze(2)  # [B, L, 1]
        # Offset that makes the second part start where the first part is at the cut,
        # faded out over SPLICE_FADE frames so the spliced motion keeps its own trajectory.
        idx = (cut - 1).clamp(min=0)
        gap = x[torch.arange(b), idx] - other[torch.arange(b), cut]  # [B, F]
        fade = (1.0 - (frame - cut.unsqueeze(1)).float() / SPLICE_FADE).clamp(0, 1)
        spliced = x * (1 - after) + (other + gap.unsqueeze(1) * fade.unsqueeze(2)) * after
        use = (torch.rand(b, generator=gen) < tc.aug_splice).to(dev).view(b, 1, 1)
        x = torch.where(use, spliced, x)
        if frames is not None:
            fs = frames * (1 - after) + torch.roll(frames, 1, dims=0) * after
            frames = torch.where(use, fs, frames)
    if tc.aug_scale > 0:
        s = torch.exp((torch.rand(b, 1, 1, generator=gen) * 2 - 1) * tc.aug_scale).to(dev)
        mu = x.mean(dim=1, keepdim=True)
        x = mu + (x - mu) * s
    if tc.aug_offset > 0:
        c = torch.randn(b, 1, f, generator=gen).to(dev) * tc.aug_offset
        d = torch.randn(b, 1, f, generator=gen).to(dev) * tc.aug_offset
        ramp = (torch.arange(n, device=dev).float() / n - 0.5).view(1, n, 1)
        x = x + c + d * ramp
    return x if frames is None else (x, frames)


def cond_noise(e: torch.Tensor, sigma: float, gen: torch.Generator) -> torch.Tensor:
    """`--cond-noise σ`: each prosody vector moved by N(0, σ²) per value and put back on the
    unit sphere the encoder's vectors live on, so the denoiser learns a neighbourhood of each
    training vector rather than the point (σ 0: unchanged, and nothing is drawn)."""
    if sigma <= 0:
        return e
    n = torch.randn(e.shape, generator=gen).to(e.device)
    return nn.functional.normalize(e + sigma * n, dim=-1)


def losses(model: nn.Module, sched: Schedule, x0: torch.Tensor, e: torch.Tensor,
           tc: TrainConfig, gen: torch.Generator, frames: torch.Tensor | None = None
           ) -> tuple[torch.Tensor, torch.Tensor]:
    if frames is None:
        x0 = augment(x0, tc, gen)
    else:
        x0, frames = augment(x0, tc, gen, frames)
    b = x0.shape[0]
    dev = x0.device
    t = torch.randint(0, sched.num_steps, (b,), generator=gen)
    if tc.t_low_frac > 0:
        low = torch.rand(b, generator=gen) < tc.t_low_frac
        t = torch.where(low, torch.randint(0, min(tc.t_low_max, sched.num_steps), (b,),
                                           generator=gen), t)
    t = t.to(dev)
    eps = torch.randn(x0.shape, generator=gen).to(dev)
    x_t = q_sample(sched, x0, t, eps)
    drop = (torch.rand(b, generator=gen) < tc.cond_drop_prob).to(dev)
    e = cond_noise(e, tc.cond_noise, gen)
    # Condition dropout drops the prosody vector and the frame features together.
    kw = {} if frames is None else {"frames": frames}
    if tc.pos_offset > 0:
        # Random absolute positions: the frame position alone must not say which training
        # window this is (README "Snaps": the bundled model keyed its memorised windows on
        # pe rows, and snapped at the same absolute frame whatever the input).
        kw["pos_offset"] = torch.randint(0, tc.pos_offset + 1, (b,), generator=gen).to(dev)
    x0_hat = model(x_t, t, e, uncond=drop, **kw)
    w = None
    if tc.hand_weight != 1.0:
        if not tc.hand_weight > 0:  # NaN too
            raise ValueError(f"--hand-weight {tc.hand_weight} must be > 0")
        w = torch.ones(x0.shape[-1], device=dev)
        w[39:] = tc.hand_weight
    mse = _mean((x0_hat - x0).pow(2), w)
    vel = velocity_loss(x0_hat, x0, w)
    return mse, vel


def _ddp() -> tuple[int, int, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend=backend)
    if torch.cuda.is_available():
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        return rank, world, torch.device("cuda", local)
    return rank, world, torch.device("cpu")


def load_init(model: MDM, init: dict, log=print) -> None:
    """`--init` weights into `model`, strictly, except that a model with frame features may
    start from one without: its `embed_frames` then starts at zero, so training begins from
    exactly the other model's predictions."""
    missing = [k for k in model.state_dict() if k not in init]
    if model.embed_frames is not None and missing and all(k.startswith("embed_frames.") for k in missing):
        with torch.no_grad():
            model.embed_frames.weight.zero_()
            model.embed_frames.bias.zero_()
        model.load_state_dict(init, strict=False)
        log("  --init has no frame features: embed_frames starts at zero")
        return
    model.load_state_dict(init)


def train(tc: TrainConfig, prepared: Prepared, prosody_dim: int, max_frames: int,
          out_dir: str | Path, resume: str | Path | None = None, log=print,
          cfg_diffusion=None, init: dict | None = None, mfa_channels: int = 0) -> dict:
    """Run the loop; returns a dict with the final EMA denoiser state, its config and the
    loss history. Rank 0 writes `out_dir/checkpoint.pt` and `out_dir/loss.png`."""
    rank, world, device = _ddp()
    out_dir = Path(out_dir)
    if rank == 0:
        out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(tc.seed)
    dcfg = denoiser_config(tc, prosody_dim, max_frames, mfa_channels)
    model = MDM(dcfg).to(device)
    set_attn_dropout(model, tc.attn_dropout)
    if init is not None:  # `--init`: another model's (EMA) weights; the config must match
        load_init(model, init, log)
    ema = copy.deepcopy(model).eval()
    for p in ema.parameters():
        p.requires_grad_(False)
    opt = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    history: list[dict] = []
    step = 0
    if resume:
        ck = torch.load(str(resume), map_location="cpu", weights_only=True)
        model.load_state_dict(ck["model"])
        ema.load_state_dict(ck["ema"])
        opt.load_state_dict(ck["opt"])
        step, history = ck["step"], ck["history"]
        log(f"resumed from {resume} at step {step}")
    net: nn.Module = model
    if world > 1:
        net = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
    dc = cfg_diffusion if cfg_diffusion is not None else preset(tc.model_preset).diffusion
    sched = Schedule.make("", steps=dc.steps, s=dc.cosine_s, max_beta=dc.max_beta)
    gen = torch.Generator().manual_seed(tc.seed * 1000 + rank + 7919 * step)
    # The windows go to the device once; each step only indexes them.
    buckets = {k: (x.to(device), e.to(device), f.to(device))
               for k, (x, e, f) in prepared.buckets.items()}
    lengths = sorted(buckets)
    per_rank_tokens = max(1, tc.tokens // world)
    prog = Progress(tc.steps, "denoiser", log=log, start=step, enabled=rank == 0)
    t0 = time.time()
    model.train()
    run_mse = run_vel = 0.0
    n_run = 0
    while step < tc.steps:
        length = lengths[int(torch.randint(0, len(lengths), (1,), generator=gen))]
        xs, es, fs = buckets[length]
        bsz = max(1, min(len(xs), per_rank_tokens // length))
        idx = torch.randint(0, len(xs), (bsz,), generator=gen).to(device)
        x0 = xs[idx]
        if es.shape[1] == 1:
            e = es[idx, 0]
        else:  # one of each window's prosody vectors (the audio at one of the gains)
            e = es[idx, torch.randint(0, es.shape[1], (bsz,), generator=gen).to(device)]
        lr = learning_rate(tc, step)
        for g in opt.param_groups:
            g["lr"] = lr
        frames = fs[idx] if dcfg.frame_dim else None
        mse, vel = losses(net, sched, x0, e, tc, gen, frames)
        loss = mse + tc.lambda_vel * vel
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if tc.grad_clip:
            nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
        opt.step()
        with torch.no_grad():
            for pe, pm in zip(ema.parameters(), model.parameters()):
                pe.lerp_(pm, 1 - tc.ema)
        step += 1
        run_mse += float(mse.detach())
        run_vel += float(vel.detach())
        n_run += 1
        if step % tc.log_every == 0 or step == tc.steps:
            history.append({"step": step, "mse": run_mse / n_run, "vel": run_vel / n_run,
                            "loss": (run_mse + tc.lambda_vel * run_vel) / n_run,
                            "minutes": (time.time() - t0) / 60})
            run_mse = run_vel = 0.0
            n_run = 0
        prog.update(step, loss=float(loss.detach()), mse=float(mse.detach()), lr=lr)
        out_of_time = bool(tc.max_minutes) and (time.time() - t0) / 60 > tc.max_minutes
        if tc.max_minutes and world > 1:
            # Every rank joins this all-reduce every step, so all stop at the same step.
            flag = torch.tensor([1.0 if out_of_time else 0.0], device=device)
            dist.all_reduce(flag)
            out_of_time = bool(flag.item())
        if rank == 0 and (step % tc.checkpoint_every == 0 or step == tc.steps or out_of_time):
            save_checkpoint(out_dir / "checkpoint.pt", model, ema, opt, step, history, tc, dcfg)
            plot_loss(history, out_dir / "loss.png")
        if out_of_time:
            log(f"stopping at step {step}: --max-minutes {tc.max_minutes} reached")
            break
    prog.close()
    if world > 1:
        dist.barrier()
    return {"ema": {k: v.detach().cpu() for k, v in ema.state_dict().items()},
            "denoiser_config": dcfg, "history": history, "step": step, "rank": rank,
            "world": world}


def save_checkpoint(path: Path, model, ema, opt, step, history, tc, dcfg) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "ema": ema.state_dict(), "opt": opt.state_dict(),
                "step": step, "history": history, "train_config": dataclasses.asdict(tc),
                "denoiser_config": dataclasses.asdict(dcfg)}, str(tmp))
    os.replace(tmp, path)


def plot_loss(history: list[dict], path: Path) -> None:
    if not history:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [h["step"] for h in history]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(steps, [h["loss"] for h in history], label="total")
    ax.plot(steps, [h["mse"] for h in history], label="MSE (x0)")
    ax.plot(steps, [h["vel"] for h in history], label="velocity")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss (normalised units)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


def model_config_for(tc: TrainConfig, dcfg: DenoiserConfig, enc_cfg, max_frames: int) -> ModelConfig:
    cfg = preset(tc.model_preset)
    cfg.prosody_encoder = enc_cfg
    cfg.denoiser = dcfg
    cfg.diffusion.cond_drop_prob = tc.cond_drop_prob
    cfg.motion.max_frames = max_frames
    cfg.validate()
    return cfg


