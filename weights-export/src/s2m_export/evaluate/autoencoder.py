"""The motion autoencoder behind our FGD: trained on the same training windows as the
denoiser (normalised motion, 32-frame windows), so its FGD values are only comparable between
models evaluated with the same autoencoder - never with published FGD numbers (those use the
autoencoders of the TalkSHOW/BEAT papers, trained on the full datasets).

Encoder: Conv1d(129, 128, 3) -> ReLU -> Conv1d(128, 128, 4, stride 2) -> ReLU ->
Conv1d(128, 128, 4, stride 2) -> ReLU -> mean over time -> Linear(128, 32) = the code.
Decoder: Linear(32, 128 * 8) -> ConvTranspose x2 -> Conv1d(128, 129, 3).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

WINDOW = 32
CODE = 32


class MotionAE(nn.Module):
    def __init__(self, dim: int = 129, hidden: int = 128, code: int = CODE):
        super().__init__()
        self.enc = nn.Sequential(
            nn.Conv1d(dim, hidden, 3, padding=1), nn.ReLU(),
            nn.Conv1d(hidden, hidden, 4, stride=2, padding=1), nn.ReLU(),
            nn.Conv1d(hidden, hidden, 4, stride=2, padding=1), nn.ReLU(),
        )
        self.code = nn.Linear(hidden, code)
        self.expand = nn.Linear(code, hidden * (WINDOW // 4))
        self.dec = nn.Sequential(
            nn.ReLU(),
            nn.ConvTranspose1d(hidden, hidden, 4, stride=2, padding=1), nn.ReLU(),
            nn.ConvTranspose1d(hidden, hidden, 4, stride=2, padding=1), nn.ReLU(),
            nn.Conv1d(hidden, dim, 3, padding=1),
        )
        self.hidden = hidden

    def encode(self, x: torch.Tensor) -> torch.Tensor:  # [B, W, D] -> [B, code]
        return self.code(self.enc(x.transpose(1, 2)).mean(2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = self.expand(self.encode(x)).view(x.shape[0], self.hidden, WINDOW // 4)
        return self.dec(z).transpose(1, 2)


def windows_of(motions: list[np.ndarray], stride: int = 8) -> np.ndarray:
    out = [m[s:s + WINDOW] for m in motions for s in range(0, m.shape[0] - WINDOW + 1, stride)]
    return np.stack(out).astype(np.float32) if out else np.zeros((0, WINDOW, 129), np.float32)


def train_ae(train_windows: np.ndarray, steps: int = 600, seed: int = 0, log=print) -> MotionAE:
    torch.manual_seed(seed)
    ae = MotionAE()
    opt = torch.optim.AdamW(ae.parameters(), lr=1e-3)
    x = torch.from_numpy(train_windows)
    g = torch.Generator().manual_seed(seed)
    for step in range(steps):
        b = x[torch.randint(0, len(x), (64,), generator=g)]
        loss = (ae(b) - b).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if (step + 1) % 200 == 0:
            log(f"  motion autoencoder: step {step + 1}/{steps} reconstruction MSE {float(loss.detach()):.4f}")
    ae.eval()
    return ae


@torch.no_grad()
def codes(ae: MotionAE, windows: np.ndarray) -> np.ndarray:
    return ae.encode(torch.from_numpy(windows)).numpy().astype(np.float64)
