"""Windowed generation: the PyTorch reference of `s2m_core::windowed` (audio longer than a window).

This docstring is the specification; `crates/s2m-core/src/windowed.rs` (`Streamer::push`,
`Streamer::finish`, `Streamer::run_window`) and `crates/s2m-core/src/diffusion/mod.rs`
(`Inpaint::apply`, applied by `diffusion/cpu.rs` `CpuSampler::sample`) are what it mirrors, and
`weights-export/tests/test_windowed.py` runs the `s2m` binary against it.

Windows. N = len(a16) * fps // 16000 motion frames; W, O, C = window, overlap, crossfade
frames, 2 <= W <= max_frames, 1 <= O < W, 0 <= C < O (`resolve`). Audio that fits one window
(N <= W) is ONE sampling call, exactly `pipeline::generate`'s. Otherwise (`plan`):

    window 0   [0, W)
    window k   [s_k, s_k + W),  s_k = e_{k-1} - O,  while N > s_k + W (strictly more audio follows)
    last       [min(e_{k-1} - O, N - W), N)         (so it can start earlier and overlap more)

which is 1 + ceil((N - W) / (W - O)) windows (`count`).

Conditioning of window [s, e): the prosody vector and (a model with frame features) the
`[e - s, frame_dim]` features (`frame_features.py`) from ONE encoder pass over exactly its
frames' samples `a16[sample_of(s) : sample_of(e)]`, sample_of(f) = f * 16000 // fps. A model
without frame features reads its LAST window's audio (and a single window's) to the end of
the stream, partial frame included. A caller's prosody vector replaces the prosody vector of
every window; frame features still come from the speech.

Noise of window k: seed_k = seed + k * WINDOW_SEED_STRIDE (mod 2^64; window 0 uses `seed`).
Sample b draws from the portable stream seed_k + b (`noise.py`): x_T and one z per step as
any sampling call (`[K+1, n, 129]`, n = e - s), then the seam's forward noise eps `[P, 129]` at
the elements after them, (K+1)·n·129 onwards.

The seam (every window but the first). The previous window [p, p + W) left its normalised x0
(after its own crossfade). Window k = [s, e) shares [s, p + W) with it:
- the first P = p + W - C - s shared frames, [s, p + W - C), are PINNED: before every denoiser
  call of spaced step j (DDPM and DDIM alike) x_t's first P frames are REPLACED by
  `f32(sqrt(abar_j)) * known + f32(sqrt(1 - abar_j)) * eps` (known = the previous x0 on those
  frames; abar_j the respaced schedule's alphas_cumprod, float64, rounded once), and the step
  update then reads that replaced x_t; the same eps every step (a fixed forward-noise path,
  consistent with DDIM's deterministic trajectory). Nothing else touches those frames: the
  window's own output on them is discarded (they were emitted from the previous window).
- the last C shared frames, f in [p + W - C, p + W), are free in window k and CROSSFADED into
  its x0 (normalised units, float32): x0_k[f] = old + w * (x0_k[f] - old), old = x0_{k-1}[f],
  w = f32(f - (p + W - C) + 1) / f32(C + 1) (1/(C+1) .. C/(C+1)).
Emission: window k hands out frames [emitted, e - C) of its crossfaded x0 (the last window: up
to N), so each frame is final once; motion = x0 * motion_std + motion_mean (float32).

The alternative not taken is MDM's in-betweening (`sample/edit.py --edit_mode in_between`,
`diffusion/gaussian_diffusion.py` `p_mean_variance`): there the MODEL'S x0 estimate is
overwritten on the known frames, `x0_hat = x0_hat * ~mask + known * mask`, before the
posterior mean / DDIM update, and x_t is left as the sampler made it. Both are defensible;
Rust replaces x_t (issue 23 keeps it), and this reference does the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from . import frame_features as ff
from . import noise as portable_noise
from .diffusion import Schedule, step
from .mdm import guided

SAMPLE_RATE = 16000
DEFAULT_OVERLAP = 30  # frames (windowed.rs DEFAULT_OVERLAP)
DEFAULT_CROSSFADE = 15  # frames (windowed.rs DEFAULT_CROSSFADE; the CLI caps it at O - 1)
DEFAULT_DDIM_STEPS = 20  # pipeline.rs DEFAULT_DDIM_STEPS
WINDOW_SEED_STRIDE = 0x9E3779B97F4A7C15  # the 64-bit golden ratio (windowed.rs)
MASK64 = (1 << 64) - 1


def resolve(max_frames: int, window: int | None = None, overlap: int = DEFAULT_OVERLAP,
            crossfade: int = DEFAULT_CROSSFADE) -> tuple[int, int, int]:
    """(W, O, C) checked as `WindowOptions::resolve`: 2 <= W <= max_frames, 1 <= O < W, C < O."""
    w = max_frames if window is None else window
    if not 2 <= w <= max_frames:
        raise ValueError(f"window = {w} frames must be in 2..={max_frames} "
                         "(the model's max_frames)")
    if not 1 <= overlap < w:
        raise ValueError(f"overlap = {overlap} frames must be in 1..{w} (less than the window)")
    if not 0 <= crossfade < overlap:
        raise ValueError(f"crossfade = {crossfade} frames must be less than the overlap "
                         f"({overlap})")
    return w, overlap, crossfade


def default_crossfade(overlap: int) -> int:
    """The crossfade `s2m generate` uses when none is given (`crates/s2m-cli/src/main.rs`
    `WindowOptions::default_crossfade`): DEFAULT_CROSSFADE, capped at half the overlap."""
    return min(DEFAULT_CROSSFADE, overlap // 2)


def count(w: int, o: int, frames: int) -> int:
    """Windows for `frames` frames: 1 if they fit one window, else 1 + ceil((N - W) / (W - O))."""
    return 1 if frames <= w else 1 + -(-(frames - w) // (w - o))


def plan(frames: int, w: int, o: int) -> list[tuple[int, int]]:
    """The windows [start, end) of `frames` frames, in order (module docstring)."""
    if frames <= w:
        return [(0, frames)]
    spans = []
    start = 0
    while frames > start + w:
        spans.append((start, start + w))
        start += w - o
    prev_end = spans[-1][1]
    spans.append((min(prev_end - o, frames - w), frames))
    return spans


@dataclass(frozen=True)
class Seam:
    """Where window `k` (>= 1) meets window k-1: frames [start, pinned_end) pinned,
    [pinned_end, prev_end) crossfaded (pinned_end = prev_end - C)."""

    k: int
    start: int
    pinned_end: int
    prev_end: int

    @property
    def jumps(self) -> range:
        """The one-frame jumps x[n+1] - x[n] of the handover: from the last frame of window k-1
        alone (pinned_end - 1) into the crossfade, to its last frame into window k alone."""
        return range(self.pinned_end - 1, self.prev_end)


def seams(spans: list[tuple[int, int]], w: int, c: int) -> list[Seam]:
    """The seams of a plan (empty for one window)."""
    return [Seam(k, spans[k][0], spans[k - 1][0] + w - c, spans[k - 1][0] + w)
            for k in range(1, len(spans))]


def sample_of(frame: int, fps: int = 30) -> int:
    """First 16 kHz sample of motion frame `frame`."""
    return frame * SAMPLE_RATE // fps


def window_seed(seed: int, k: int) -> int:
    """Window k's batch seed: seed + k * WINDOW_SEED_STRIDE (mod 2^64)."""
    return (seed + k * WINDOW_SEED_STRIDE) & MASK64


def seam_noise(seed: int, batch: int, steps: int, frames: int, pinned: int,
               dim: int = 129) -> np.ndarray:
    """eps [batch, pinned, dim] of a window of `frames` frames and `steps` kept steps: stream
    seed + b, elements (steps + 1) * frames * dim onwards (after x_T and the steps' z)."""
    start = (steps + 1) * frames * dim
    return np.stack([portable_noise.normals((seed + b) & MASK64, pinned * dim, start)
                     .reshape(pinned, dim) for b in range(batch)])


def crossfade_weights(c: int) -> np.ndarray:
    """[C] float32: (i + 1) / (C + 1), the new window's weight on the i-th crossfaded frame."""
    return np.arange(1, c + 1, dtype=np.float32) / np.float32(c + 1)


def schedule_of(model, sampler: str, steps: int | None) -> Schedule:
    """`Model::schedule`: DDIM `ddimK` (K default 20), DDPM section counts `K` (default all T)."""
    dc = model.cfg.diffusion
    if sampler == "ddim":
        spacing = f"ddim{steps or DEFAULT_DDIM_STEPS}"
    elif sampler == "ddpm":
        spacing = str(steps or dc.steps)
    else:
        raise ValueError(f"unknown sampler {sampler!r} (ddpm or ddim)")
    return Schedule.make(spacing, steps=dc.steps, s=dc.cosine_s, max_beta=dc.max_beta)


def _f32(v: float) -> Tensor:
    return torch.tensor(v, dtype=torch.float64).float()


@torch.no_grad()
def sample_inpainted(denoise, sched: Schedule, noise: Tensor, sampler: str = "ddim",
                     eta: float = 0.0, known: Tensor | None = None,
                     eps: Tensor | None = None) -> Tensor:
    """`diffusion.sample` with the seam's inpainting (module docstring): noise [B, K+1, n, F];
    known, eps [B, P, F] or None (free sampling, then `diffusion.sample` bit for bit)."""
    k = sched.num_steps
    if noise.shape[1] != k + 1:
        raise ValueError(f"noise has {noise.shape[1]} draws, schedule needs K+1 = {k + 1}")
    x = noise[:, 0].float()
    p = 0 if known is None else known.shape[1]
    for i, j in enumerate(range(k - 1, -1, -1)):
        if p:
            ab = float(sched.alphas_cumprod[j])
            x = x.clone()
            x[:, :p] = _f32(np.sqrt(ab)) * known + _f32(np.sqrt(1.0 - ab)) * eps
        t = torch.full((x.shape[0],), int(sched.timesteps[j]), dtype=torch.int64)
        x0_hat = denoise(x, t)
        z = noise[:, 1 + i].float()
        x = step(sampler, sched, j, x0_hat, x, z, eta)
    return x


@torch.no_grad()
def condition(model, span: np.ndarray, frames: int, prosody: Tensor | None = None
              ) -> tuple[Tensor, np.ndarray | None]:
    """`Model::condition`: the prosody vector [E] (`prosody` when given) and, for a model with
    frame features, the [frames, frame_dim] features of `span` (exactly the window's samples),
    from one encoder pass."""
    span = np.ascontiguousarray(span, dtype=np.float32)
    kind = model.cfg.denoiser.frame_features
    if prosody is not None and not kind:
        return prosody.float(), None
    e, mfa = ff.encode(model.prosody_encoder, model.gcmvn_mean, model.gcmvn_std, span)
    feats = ff.features(kind, span, frames, mfa) if kind else None
    return (e if prosody is None else prosody.float()), feats


@dataclass
class Windowed:
    """A windowed generation: motion [B, N, 129] (denormalised, radians), its windows and
    seams, and each window's prosody vector."""

    motion: np.ndarray
    spans: list[tuple[int, int]]
    seams: list[Seam]
    prosody: list[Tensor]


@torch.no_grad()
def generate(model, a16: np.ndarray, sampler: str = "ddim", steps: int | None = None,
             eta: float = 0.0, guidance: float | None = None, seed: int = 0,
             num_samples: int = 1, window: int | None = None, overlap: int = DEFAULT_OVERLAP,
             crossfade: int = DEFAULT_CROSSFADE, prosody: Tensor | None = None,
             _plant: str = "") -> Windowed:
    """`s2m generate` on 16 kHz mono audio `a16` with windows of `window` frames (default the
    model's max_frames), overlapping by `overlap`, crossfading `crossfade` (module docstring).
    `_plant` is for the tests only: a named, deliberate bug ("late": the pinned frames taken
    one frame late; "reversed": the crossfade weights reversed) that the comparison with the
    Rust loop must catch."""
    fps = model.cfg.motion.fps
    dim = model.cfg.motion.dim
    n = len(a16) * fps // SAMPLE_RATE
    if n == 0:
        raise ValueError(f"audio too short: {len(a16)} samples at 16 kHz give 0 motion frames")
    w, o, c = resolve(model.cfg.motion.max_frames, window, overlap, crossfade)
    sched = schedule_of(model, sampler, steps)
    k_steps = sched.num_steps
    g = model.cfg.diffusion.guidance_scale if guidance is None else guidance
    exact = bool(model.cfg.denoiser.frame_features)
    b = num_samples
    spans = plan(n, w, o)
    out = torch.zeros(b, n, dim)
    emitted = 0
    prev: tuple[int, Tensor] | None = None
    used: list[Tensor] = []
    for k, (s, e) in enumerate(spans):
        last = k == len(spans) - 1
        frames = e - s
        lo = sample_of(s, fps)
        hi = len(a16) if last and not exact else min(sample_of(e, fps), len(a16))
        e_k, feats = condition(model, a16[lo:hi], frames, prosody)
        used.append(e_k)
        seed_k = window_seed(seed, k)
        noise = torch.from_numpy(portable_noise.batch_noise(seed_k, b, k_steps, frames, dim))
        known = eps = None
        if prev is not None:
            ps, px = prev
            pinned = ps + w - c - s
            at = s - ps + (1 if _plant == "late" else 0)
            known = px[:, at:at + pinned]
            if known.shape[1] < pinned:  # the planted shift runs off the end: repeat the last
                known = torch.cat([known, known[:, -1:].expand(-1, pinned - known.shape[1], -1)], 1)
            eps = torch.from_numpy(seam_noise(seed_k, b, k_steps, frames, pinned, dim))
        pros = e_k.unsqueeze(0).expand(b, -1)
        fr = None if feats is None else torch.from_numpy(feats).unsqueeze(0).expand(b, -1, -1)

        def denoise(x, t, pros=pros, fr=fr):
            return guided(model.denoiser, x, t, pros, g, frames=fr)

        x0 = sample_inpainted(denoise, sched, noise, sampler, eta, known, eps)
        if not torch.isfinite(x0).all():
            raise FloatingPointError(f"window {k} (frames {s}..{e}): non-finite sample")
        if prev is not None:
            ps, px = prev
            fade_start, prev_end = ps + w - c, ps + w
            wts = crossfade_weights(c)
            if _plant == "reversed":
                wts = wts[::-1].copy()
            wt = torch.from_numpy(wts).view(1, -1, 1)
            old = px[:, fade_start - ps:prev_end - ps]
            new = x0[:, fade_start - s:prev_end - s]
            x0[:, fade_start - s:prev_end - s] = old + wt * (new - old)
        keep = e if last else e - c
        assert emitted >= s, (emitted, s)
        out[:, emitted:keep] = x0[:, emitted - s:keep - s]
        emitted = keep
        prev = (s, x0)
    motion = (out * model.motion_std + model.motion_mean).numpy()
    return Windowed(motion, spans, seams(spans, w, c), used)
