"""Gaussian diffusion with x0 prediction, cosine schedule, respacing, DDPM and DDIM (SPEC §4).

Follows MDM's `diffusion/gaussian_diffusion.py` + `respace.py`: schedule arrays in float64,
each per-step element cast to float32 where it is used and the rest of the step in float32,
fixed-small variance, no x0 clamping (clip_denoised=False as every MDM caller passes), the
model called with the ORIGINAL timestep index, and one noise draw per step (even at t = 0
or eta = 0). Noise is always injected: `[K+1, N, F]` per sample (x_T then one z per step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import Tensor

from . import noise as portable_noise


def cosine_betas(steps: int = 1000, s: float = 0.008, max_beta: float = 0.999) -> np.ndarray:
    """beta_i = min(1 - abar((i+1)/T) / abar(i/T), max_beta), abar(u) = cos((u+s)/(1+s) pi/2)^2."""

    def abar(u: float) -> float:
        return math.cos((u + s) / (1 + s) * math.pi / 2) ** 2

    return np.array(
        [min(1 - abar((i + 1) / steps) / abar(i / steps), max_beta) for i in range(steps)],
        dtype=np.float64,
    )


def space_timesteps(num_timesteps: int, spacing: str) -> tuple[list[int], str]:
    """Kept timesteps (sorted) and the rule used ("ddim" or "sections").

    `"ddimK"`: the smallest stride s with len(range(0, T, s)) == K; if none exists, falls back
    to one section of K (the reference raises there). `"c0,c1,..."`: section counts, each
    section strided with round-half-to-even on the accumulated float64 position.
    An empty string keeps all T steps.
    """
    if spacing == "":
        spacing = str(num_timesteps)
    if spacing.startswith("ddim"):
        k = int(spacing[len("ddim"):])
        if not 1 <= k <= num_timesteps:
            raise ValueError(f"ddim{k}: need 1 <= K <= {num_timesteps}")
        for stride in range(1, num_timesteps):
            if len(range(0, num_timesteps, stride)) == k:
                return sorted(range(0, num_timesteps, stride)), "ddim"
        if k == num_timesteps:
            return list(range(num_timesteps)), "ddim"
        counts = [k]
    else:
        counts = [int(c) for c in spacing.split(",")]
    size_per = num_timesteps // len(counts)
    extra = num_timesteps % len(counts)
    start = 0
    kept: list[int] = []
    for i, count in enumerate(counts):
        size = size_per + (1 if i < extra else 0)
        if count > size or count < 0:
            raise ValueError(f"cannot take {count} steps from a section of {size}")
        stride = 1.0 if count <= 1 else (size - 1) / (count - 1)
        cur = 0.0
        for _ in range(count):
            kept.append(start + round(cur))  # Python round: half to even
            cur += stride
        start += size
    return sorted(set(kept)), "sections"


@dataclass
class Schedule:
    """float64 arrays of a (respaced) schedule, MDM names."""

    timesteps: np.ndarray  # int64 original indices S_j
    betas: np.ndarray
    alphas_cumprod: np.ndarray
    alphas_cumprod_prev: np.ndarray
    posterior_variance: np.ndarray
    posterior_log_variance_clipped: np.ndarray
    posterior_mean_coef1: np.ndarray
    posterior_mean_coef2: np.ndarray
    sqrt_recip_alphas_cumprod: np.ndarray
    sqrt_recipm1_alphas_cumprod: np.ndarray
    rule: str = "sections"

    ARRAYS = (
        "timesteps", "betas", "alphas_cumprod", "alphas_cumprod_prev", "posterior_variance",
        "posterior_log_variance_clipped", "posterior_mean_coef1", "posterior_mean_coef2",
        "sqrt_recip_alphas_cumprod", "sqrt_recipm1_alphas_cumprod",
    )

    @property
    def num_steps(self) -> int:
        return len(self.betas)

    @staticmethod
    def from_betas(betas: np.ndarray, timesteps: np.ndarray, rule: str = "sections") -> "Schedule":
        betas = np.asarray(betas, dtype=np.float64)
        alphas = 1.0 - betas
        ac = np.cumprod(alphas, axis=0)
        ac_prev = np.append(1.0, ac[:-1])
        post_var = betas * (1.0 - ac_prev) / (1.0 - ac)
        # log sigma^2 "clipped": sigma^2_0 = 0, so position 0 uses sigma^2_1.
        if len(post_var) > 1:
            post_log = np.log(np.append(post_var[1], post_var[1:]))
        else:
            post_log = np.log(np.maximum(post_var, 1e-20))
        return Schedule(
            timesteps=np.asarray(timesteps, dtype=np.int64),
            betas=betas,
            alphas_cumprod=ac,
            alphas_cumprod_prev=ac_prev,
            posterior_variance=post_var,
            posterior_log_variance_clipped=post_log,
            posterior_mean_coef1=betas * np.sqrt(ac_prev) / (1.0 - ac),
            posterior_mean_coef2=(1.0 - ac_prev) * np.sqrt(alphas) / (1.0 - ac),
            sqrt_recip_alphas_cumprod=np.sqrt(1.0 / ac),
            sqrt_recipm1_alphas_cumprod=np.sqrt(1.0 / ac - 1),
            rule=rule,
        )

    @staticmethod
    def make(
        spacing: str = "", steps: int = 1000, s: float = 0.008, max_beta: float = 0.999
    ) -> "Schedule":
        """The reference path: base cosine betas -> abar -> kept subset -> beta' rebuilt."""
        base = Schedule.from_betas(cosine_betas(steps, s, max_beta), np.arange(steps))
        kept, rule = space_timesteps(steps, spacing)
        keep = set(kept)
        new_betas = []
        last = 1.0
        for i, ac in enumerate(base.alphas_cumprod):
            if i in keep:
                new_betas.append(1 - ac / last)
                last = ac
        return Schedule.from_betas(np.array(new_betas), np.array(kept), rule)


# A denoiser call: (x_t [B,N,F], original t [B] int64) -> x0_hat [B,N,F].
Denoise = Callable[[Tensor, Tensor], Tensor]


def _f32(v: float) -> Tensor:
    return torch.tensor(v, dtype=torch.float64).float()


def ddpm_step(sched: Schedule, j: int, x0_hat: Tensor, x_t: Tensor, z: Tensor) -> Tensor:
    """mean = coef1*x0 + coef2*x_t; x_{t-1} = mean + (j>0) * exp(0.5 * log sigma^2) * z."""
    c1 = _f32(sched.posterior_mean_coef1[j])
    c2 = _f32(sched.posterior_mean_coef2[j])
    logvar = _f32(sched.posterior_log_variance_clipped[j])
    mean = c1 * x0_hat + c2 * x_t
    nonzero = torch.tensor(1.0 if j != 0 else 0.0, dtype=torch.float32)
    return mean + nonzero * torch.exp(0.5 * logvar) * z


def step(sampler: str, sched: Schedule, j: int, x0_hat: Tensor, x_t: Tensor, z: Tensor,
         eta: float) -> Tensor:
    """One reverse step of `sampler` ("ddpm" or "ddim", with `eta`) at spaced step j."""
    if sampler == "ddpm":
        return ddpm_step(sched, j, x0_hat, x_t, z)
    if sampler == "ddim":
        return ddim_step(sched, j, x0_hat, x_t, z, eta)
    raise ValueError(f"unknown sampler {sampler!r} (ddpm or ddim)")


def ddim_step(
    sched: Schedule, j: int, x0_hat: Tensor, x_t: Tensor, z: Tensor, eta: float
) -> Tensor:
    """eps from x0; sigma = eta sqrt((1-ab')/(1-ab)) sqrt(1-ab/ab');
    x_prev = x0 sqrt(ab') + sqrt(1-ab'-sigma^2) eps + (j>0) sigma z (all float32)."""
    eps = (_f32(sched.sqrt_recip_alphas_cumprod[j]) * x_t - x0_hat) / _f32(
        sched.sqrt_recipm1_alphas_cumprod[j]
    )
    ab = _f32(sched.alphas_cumprod[j])
    ab_prev = _f32(sched.alphas_cumprod_prev[j])
    sigma = eta * torch.sqrt((1 - ab_prev) / (1 - ab)) * torch.sqrt(1 - ab / ab_prev)
    mean_pred = x0_hat * torch.sqrt(ab_prev) + torch.sqrt(1 - ab_prev - sigma**2) * eps
    nonzero = torch.tensor(1.0 if j != 0 else 0.0, dtype=torch.float32)
    return mean_pred + nonzero * sigma * z


def sample(
    denoise: Denoise,
    sched: Schedule,
    noise: Tensor,
    sampler: str = "ddpm",
    eta: float = 0.0,
    trace: list[Tensor] | None = None,
) -> Tensor:
    """Run the loop j = K-1 .. 0. noise [B, K+1, N, F] (or [K+1, N, F] for one sample):
    noise[:, 0] = x_T, noise[:, 1 + (K-1-j)] = the z drawn at step j. Returns x_0 [B, N, F]
    (or [N, F])."""
    single = noise.dim() == 3
    if single:
        noise = noise.unsqueeze(0)
    k = sched.num_steps
    if noise.shape[1] != k + 1:
        raise ValueError(f"noise has {noise.shape[1]} draws, schedule needs K+1 = {k + 1}")
    noise = noise.float()
    x = noise[:, 0]
    b = x.shape[0]
    for i, j in enumerate(range(k - 1, -1, -1)):
        t = torch.full((b,), int(sched.timesteps[j]), dtype=torch.int64)
        with torch.no_grad():
            x0_hat = denoise(x, t)
        z = noise[:, 1 + i]
        x = step(sampler, sched, j, x0_hat, x, z, eta)
        if trace is not None:
            trace.append(x0_hat)
    return x[0] if single else x


def portable_sample_noise(seed: int, steps: int, frames: int, dim: int = 129) -> Tensor:
    return torch.from_numpy(portable_noise.sample_noise(seed, steps, frames, dim))


def q_sample(sched: Schedule, x0: Tensor, j: Tensor, eps: Tensor) -> Tensor:
    """Training forward process x_t = sqrt(abar) x0 + sqrt(1 - abar) eps (index j per sample)."""
    ac = torch.from_numpy(sched.alphas_cumprod)[j.cpu()].float().view(-1, 1, 1).to(x0.device)
    return ac.sqrt() * x0 + (1 - ac).sqrt() * eps
