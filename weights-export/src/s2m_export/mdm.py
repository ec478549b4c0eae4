"""MDM transformer-encoder denoiser predicting x0 (SPEC §3), MDM parameter names
(`model/mdm.py`), with `embed_text` renamed `embed_prosody`.

Our layout is frame-major `[B, N, motion_dim]`; MDM's `[bs, njoints, nfeats, N]` is only an
internal convention of the original and is not reproduced: the sequence is built as
`[N+1, B, d]` (sequence-first, as MDM feeds `nn.TransformerEncoder` with batch_first=False).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from .config import DenoiserConfig

Capture = dict[str, Tensor] | None


def positional_encoding(max_len: int, d: int) -> Tensor:
    """MDM's PositionalEncoding table [max_len, d], built with the same float32 operations:
    div = exp(arange(0, d, 2).float() * (-ln(10000)/d)); pe[:, 0::2] = sin(p*div),
    pe[:, 1::2] = cos(p*div) (interleaved)."""
    pe = torch.zeros(max_len, d)
    position = torch.arange(0, max_len, dtype=torch.float).unsqueeze(1)
    div_term = torch.exp(torch.arange(0, d, 2).float() * (-math.log(10000.0) / d))
    pe[:, 0::2] = torch.sin(position * div_term)
    pe[:, 1::2] = torch.cos(position * div_term)
    return pe


class InputProcess(nn.Module):
    def __init__(self, motion_dim: int, d: int):
        super().__init__()
        self.poseEmbedding = nn.Linear(motion_dim, d)

    def forward(self, x: Tensor) -> Tensor:
        return self.poseEmbedding(x)


class OutputProcess(nn.Module):
    def __init__(self, d: int, motion_dim: int):
        super().__init__()
        self.poseFinal = nn.Linear(d, motion_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.poseFinal(x)


class TimestepEmbedder(nn.Module):
    """time_embed.0 Linear(d, d) -> SiLU -> time_embed.2 Linear(d, d), applied to pe[t]."""

    def __init__(self, d: int):
        super().__init__()
        self.time_embed = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))

    def forward(self, pe_rows: Tensor) -> Tensor:
        return self.time_embed(pe_rows)


class MDM(nn.Module):
    def __init__(self, cfg: DenoiserConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.latent_dim
        self.input_process = InputProcess(cfg.motion_dim, d)
        # Non-persistent: recomputed on load, never in the state dict / weights file.
        self.register_buffer("pe", positional_encoding(cfg.max_len, d), persistent=False)
        # MDM's PositionalEncoding applies dropout after adding pe (training only; SPEC §3).
        self.pe_dropout = nn.Dropout(cfg.dropout)
        self.embed_timestep = TimestepEmbedder(d)
        self.embed_prosody = nn.Linear(cfg.prosody_dim, d)
        # Frame-level speech conditioning (ours): each frame's features projected to the model
        # width and added to its token (before pe); absent when `frame_dim` is 0 (MDM).
        self.embed_frames = nn.Linear(cfg.frame_dim, d) if cfg.frame_dim else None
        layer = nn.TransformerEncoderLayer(
            d_model=d,
            nhead=cfg.num_heads,
            dim_feedforward=cfg.ff_size,
            dropout=cfg.dropout,
            activation=cfg.activation,
            layer_norm_eps=cfg.layer_norm_eps,
        )  # post-norm (norm_first=False), batch_first=False: as MDM
        self.seqTransEncoder = nn.TransformerEncoder(
            layer, num_layers=cfg.num_layers, enable_nested_tensor=False
        )
        self.output_process = OutputProcess(d, cfg.motion_dim)

    def forward(
        self,
        x: Tensor,
        t: Tensor,
        prosody: Tensor,
        uncond: bool | Tensor = False,
        capture: Capture = None,
        frames: Tensor | None = None,
        pos_offset: Tensor | None = None,
    ) -> Tensor:
        """x [B, N, motion_dim], t [B] int64 (ORIGINAL timestep indices), prosody [B, E],
        `frames` [B, N, frame_dim] (models with frame features only).

        `uncond` zeroes the prosody vector and the frame features together (all samples, or a
        [B] bool mask), so the null condition token is `embed_timestep(pe[t]) +
        embed_prosody.bias` and each null frame gets `embed_frames.bias`.
        Returns x0 [B, N, motion_dim].
        """
        b, n, f = x.shape
        if f != self.cfg.motion_dim:
            raise ValueError(f"denoiser input must be [B, N, {self.cfg.motion_dim}], got {list(x.shape)}")
        if n + 1 > self.cfg.max_len:
            raise ValueError(f"{n} frames exceed max_len - 1 = {self.cfg.max_len - 1}")
        if isinstance(uncond, bool):
            keep = torch.zeros(b, 1, device=x.device) if uncond else torch.ones(b, 1, device=x.device)
        else:
            keep = (~uncond.bool()).float().unsqueeze(1)
        prosody = prosody * keep
        time_emb = self.embed_timestep(self.pe[t])  # [B, d]
        token = time_emb + self.embed_prosody(prosody)  # [B, d]
        h = self.input_process(x)  # [B, N, d]
        if self.embed_frames is not None:
            if frames is None or tuple(frames.shape) != (b, n, self.cfg.frame_dim):
                got = None if frames is None else list(frames.shape)
                raise ValueError(f"frame features must be [B, N, {self.cfg.frame_dim}], got {got}")
            fe = self.embed_frames(frames * keep.unsqueeze(2))
            h = h + fe
            if capture is not None:
                capture["frame_emb"] = fe
        elif frames is not None:
            raise ValueError("this denoiser has no frame features (frame_dim 0)")
        seq = torch.cat([token.unsqueeze(1), h], dim=1).transpose(0, 1)  # [N+1, B, d]
        if pos_offset is None:
            pe = self.pe[: n + 1].unsqueeze(1)  # [N+1, 1, d]; the cond token gets pe[0]
        else:
            if int(pos_offset.max()) + n + 1 > self.cfg.max_len or int(pos_offset.min()) < 0:
                raise ValueError(f"pos_offset {pos_offset.tolist()} + {n} frames exceed max_len")
            rows = torch.cat([torch.zeros(b, 1, dtype=torch.int64, device=x.device),
                              1 + pos_offset.view(b, 1).to(x.device)
                              + torch.arange(n, device=x.device).view(1, n)], dim=1)
            pe = self.pe[rows].transpose(0, 1)  # [N+1, B, d]
        seq = self.pe_dropout(seq + pe)
        if capture is not None:
            capture["pe"] = pe[:, 0]
            capture["time_emb"] = time_emb
            capture["token"] = token
            capture["input"] = seq.transpose(0, 1)
        mask = band_mask(n + 1, self.cfg.attn_window, device=x.device)
        for i, layer in enumerate(self.seqTransEncoder.layers):
            seq = layer(seq, src_mask=mask)
            if capture is not None:
                capture[f"layers.{i}"] = seq.transpose(0, 1)
        out = self.output_process(seq[1:]).transpose(0, 1)  # drop the cond token -> [B, N, F]
        if capture is not None:
            capture["x0"] = out
        return out


def band_mask(n_tokens: int, window: int, device=None) -> Tensor | None:
    """The `attn_window` mask over the sequence [cond token, frames...] as
    `nn.TransformerEncoderLayer`'s boolean `src_mask` (True: not attended): motion frames i, j
    (tokens 1..) with |i - j| > window are cut; row and column 0 (the condition token) stay
    open, so no row is empty. None for window 0 (full attention)."""
    if window <= 0:
        return None
    idx = torch.arange(n_tokens, device=device)
    far = (idx[:, None] - idx[None, :]).abs() > window
    far[0, :] = False
    far[:, 0] = False
    return far


def guided(model: MDM, x: Tensor, t: Tensor, prosody: Tensor, scale: float,
           frames: Tensor | None = None) -> Tensor:
    """Classifier-free guidance as MDM's ClassifierFreeSampleModel: two separate passes,
    `uncond + scale * (cond - uncond)`; at scale 1 the unconditional pass is skipped. The null
    pass gets neither the prosody vector nor the frame features."""
    cond = model(x, t, prosody, uncond=False, frames=frames)
    if scale == 1.0:
        return cond
    null = model(x, t, prosody, uncond=True, frames=frames)
    s = torch.tensor(scale, dtype=torch.float32)
    return null + s * (cond - null)
