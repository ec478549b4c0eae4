"""ECAPA-TDNN expressivity encoder (SPEC §2), parameter names as in SeamlessExpressive's
`models/pretssel/ecapa_tdnn.py` so that its state dict loads verbatim.

Written from the SPEC and a reading of that file; the numerics follow it operation by
operation (LayerNorm over channels after ReLU, zero padding, attentive statistics pooling
with global context whose statistics are weighted sums with weights 1/L, eps 1e-12, final
L2 normalisation). No padding mask: one clip at a time.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .config import EcapaConfig

Capture = dict[str, Tensor] | None


class TDNNBlock(nn.Module):
    """Conv1d (zero padding d*(k-1)/2) -> ReLU -> LayerNorm over channels (eps 1e-12)."""

    def __init__(self, in_ch: int, out_ch: int, kernel: int, dilation: int, eps: float):
        super().__init__()
        self.conv = nn.Conv1d(
            in_ch, out_ch, kernel, dilation=dilation, padding=dilation * (kernel - 1) // 2
        )
        self.activation = nn.ReLU()
        self.norm = nn.LayerNorm(out_ch, eps=eps)

    def forward(self, x: Tensor) -> Tensor:  # x [B, C, T]
        x = self.activation(self.conv(x))
        return self.norm(x.transpose(1, 2)).transpose(1, 2)


class Res2NetBlock(nn.Module):
    """Split channels into `scale` chunks; y0 = x0, y1 = f0(x1), yi = f(i-1)(xi + y(i-1))."""

    def __init__(self, channels: int, scale: int, kernel: int, dilation: int, eps: float):
        super().__init__()
        width = channels // scale
        self.scale = scale
        self.blocks = nn.ModuleList(
            TDNNBlock(width, width, kernel, dilation, eps) for _ in range(scale - 1)
        )

    def forward(self, x: Tensor) -> Tensor:
        outs: list[Tensor] = []
        prev: Tensor | None = None
        for i, xi in enumerate(torch.chunk(x, self.scale, dim=1)):
            if i == 0:
                yi = xi
            elif i == 1:
                yi = self.blocks[0](xi)
            else:
                assert prev is not None
                yi = self.blocks[i - 1](xi + prev)
            outs.append(yi)
            prev = yi
        return torch.cat(outs, dim=1)


class SEBlock(nn.Module):
    """Squeeze-excitation: s = sigmoid(conv2(relu(conv1(mean_t x)))); out = s * x."""

    def __init__(self, channels: int, se_channels: int):
        super().__init__()
        self.conv1 = nn.Conv1d(channels, se_channels, 1)
        self.relu = nn.ReLU()
        self.conv2 = nn.Conv1d(se_channels, channels, 1)
        self.sigmoid = nn.Sigmoid()

    def forward(self, x: Tensor) -> Tensor:
        s = x.mean(dim=2, keepdim=True)
        s = self.sigmoid(self.conv2(self.relu(self.conv1(s))))
        return s * x


class SERes2NetBlock(nn.Module):
    """tdnn1 -> res2net_block -> tdnn2 -> se_block, plus the input (residual)."""

    def __init__(
        self, in_ch: int, out_ch: int, scale: int, se_channels: int, kernel: int, dilation: int,
        eps: float,
    ):
        super().__init__()
        self.tdnn1 = TDNNBlock(in_ch, out_ch, 1, 1, eps)
        self.res2net_block = Res2NetBlock(out_ch, scale, kernel, dilation, eps)
        self.tdnn2 = TDNNBlock(out_ch, out_ch, 1, 1, eps)
        self.se_block = SEBlock(out_ch, se_channels)
        # Seamless adds a 1x1 `shortcut` conv when in != out; no preset of ours needs it.
        self.shortcut = nn.Conv1d(in_ch, out_ch, 1) if in_ch != out_ch else None

    def forward(self, x: Tensor) -> Tensor:
        residual = self.shortcut(x) if self.shortcut is not None else x
        y = self.tdnn1(x)
        y = self.res2net_block(y)
        y = self.tdnn2(y)
        y = self.se_block(y)
        return y + residual


def _weighted_stats(x: Tensor, w: Tensor, eps: float) -> tuple[Tensor, Tensor]:
    """mean = sum_t w x; std = sqrt(clamp(sum_t w (x - mean)^2, eps)). x, w [B, C, T]."""
    mean = (w * x).sum(dim=2)
    var = (w * (x - mean.unsqueeze(2)).pow(2)).sum(dim=2)
    return mean, torch.sqrt(var.clamp(min=eps))


class AttentiveStatisticsPooling(nn.Module):
    def __init__(self, channels: int, attention_channels: int, global_context: bool, eps: float):
        super().__init__()
        self.eps = eps
        self.global_context = global_context
        in_ch = channels * 3 if global_context else channels
        self.tdnn = TDNNBlock(in_ch, attention_channels, 1, 1, eps)
        self.tanh = nn.Tanh()
        self.conv = nn.Conv1d(attention_channels, channels, 1)

    def forward(self, x: Tensor) -> Tensor:  # [B, C, T] -> [B, 2C, 1]
        length = x.shape[-1]
        if self.global_context:
            # Seamless: uniform weights mask / total = 1/L, then the weighted statistics.
            w = torch.full((x.shape[0], 1, length), 1.0, dtype=x.dtype) / float(length)
            mean, std = _weighted_stats(x, w, self.eps)
            attn_in = torch.cat(
                [x, mean.unsqueeze(2).repeat(1, 1, length), std.unsqueeze(2).repeat(1, 1, length)],
                dim=1,
            )
        else:
            attn_in = x
        attn = self.conv(self.tanh(self.tdnn(attn_in)))
        attn = F.softmax(attn, dim=2)
        mean, std = _weighted_stats(x, attn, self.eps)
        return torch.cat((mean, std), dim=1).unsqueeze(2)


class ECAPA_TDNN(nn.Module):  # noqa: N801 - the Seamless class name
    def __init__(self, cfg: EcapaConfig):
        super().__init__()
        self.cfg = cfg
        ch, ks, dl, eps = cfg.channels, cfg.kernel_sizes, cfg.dilations, cfg.eps
        self.blocks = nn.ModuleList([TDNNBlock(cfg.input_dim, ch[0], ks[0], dl[0], eps)])
        for i in range(1, len(ch) - 1):
            self.blocks.append(
                SERes2NetBlock(ch[i - 1], ch[i], cfg.res2net_scale, cfg.se_channels, ks[i], dl[i], eps)
            )
        self.mfa = TDNNBlock(sum(ch[1:-1]), ch[-1], ks[-1], dl[-1], eps)
        self.asp = AttentiveStatisticsPooling(ch[-1], cfg.attention_channels, cfg.global_context, eps)
        self.asp_norm = nn.LayerNorm(ch[-1] * 2, eps=eps)
        self.fc = nn.Conv1d(ch[-1] * 2, cfg.embed_dim, 1)
        self._init_like_seamless()

    def _init_like_seamless(self) -> None:
        gain = nn.init.calculate_gain("relu")
        for m in self.modules():
            if isinstance(m, nn.Conv1d):
                nn.init.xavier_uniform_(m.weight, gain)

    def forward(self, x: Tensor, capture: Capture = None) -> Tensor:
        """x [B, F, input_dim] (gcmvn-normalised fbank) -> L2-normalised embedding [B, E].

        With `capture` (a dict), stores `blocks.{i}` [B,C,F], `mfa` [B,C,F], `asp` [B,2C],
        `asp_norm` [B,2C], `fc` [B,E] (before the L2 normalisation).
        """
        if x.dim() != 3 or x.shape[2] != self.cfg.input_dim or x.shape[1] < 1:
            raise ValueError(f"ECAPA input must be [B, F>=1, {self.cfg.input_dim}], got {list(x.shape)}")
        h = x.transpose(1, 2)
        outs = []
        for i, block in enumerate(self.blocks):
            h = block(h)
            outs.append(h)
            if capture is not None:
                capture[f"blocks.{i}"] = h
        h = self.mfa(torch.cat(outs[1:], dim=1))
        if capture is not None:
            capture["mfa"] = h
        h = self.asp(h)
        if capture is not None:
            capture["asp"] = h.squeeze(2)
        h = self.asp_norm(h.transpose(1, 2)).transpose(1, 2)
        if capture is not None:
            capture["asp_norm"] = h.squeeze(2)
        h = self.fc(h).transpose(1, 2).squeeze(1)
        if capture is not None:
            capture["fc"] = h
        return F.normalize(h, dim=-1, eps=1e-12)
