"""Pretrain our ECAPA-TDNN prosody encoder (SeamlessExpressive's weights are gated).

Data: espeak-ng speech in many voices, rates, pitches, loudness levels and pauses
(`data.espeak`), plus the real training clips' speech (random 2 s crops). Targets, all
predicted from the L2-normalised embedding by linear heads (discarded after training):
- espeak settings: rate, pitch, loudness (log amplitude), word gap (synthetic speech only);
- measured on the crop: log-F0 mean/std, voiced fraction, energy mean/std (dB), pause
  fraction (`data.features`);
- voice: the 256-d GE2E speaker embedding of resemblyzer 0.1.4 (Apache-2.0, weights in the
  wheel), by cosine distance - distillation of a pretrained speaker encoder, so that the
  vector carries voice as well as prosody (`--teacher none` turns it off).
Every target is standardised on the training corpus; the loss is the mean of the MSEs plus
the cosine term. The encoder is then frozen and its embeddings precomputed per window.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .. import audio as audio_io
from ..config import EcapaConfig
from ..data import espeak, features
from ..data.clip import Clip
from ..ecapa_tdnn import ECAPA_TDNN
from .progress import Progress

CROP = 200  # fbank frames per training crop (2 s)
SETTING_NAMES = ["rate", "pitch", "loudness", "gap"]


@dataclass
class Item:
    fbank: np.ndarray  # [F, 80] raw log-mel
    e_db: np.ndarray  # [F]
    f0: np.ndarray  # [F]
    settings: np.ndarray | None  # [4] or None (real speech)
    voice: np.ndarray | None  # [256] teacher embedding
    name: str


def _settings(u: espeak.Utterance) -> np.ndarray:
    return np.array([u.rate / 100.0, u.pitch / 50.0, math.log(u.amplitude / 100.0), u.gap / 10.0],
                    dtype=np.float32)


def _teacher():
    from resemblyzer import VoiceEncoder

    return VoiceEncoder("cpu", verbose=False)


def _voice(teacher, a16: np.ndarray) -> np.ndarray | None:
    if teacher is None:
        return None
    from resemblyzer import preprocess_wav

    w = preprocess_wav(a16.astype(np.float32), source_sr=16000)
    if len(w) < 16000 // 2:
        w = a16.astype(np.float32)
    return teacher.embed_utterance(w).astype(np.float32)


def make_item(a16: np.ndarray, name: str, settings: np.ndarray | None, teacher) -> Item | None:
    if len(a16) < audio_io.FRAME_LENGTH + 160 * CROP:
        return None
    fb = audio_io.fbank(torch.from_numpy(a16)).numpy()
    n = fb.shape[0]
    return Item(fbank=fb, e_db=features.energy_db(a16)[:n], f0=features.f0(a16)[:n],
                settings=settings, voice=_voice(teacher, a16), name=name)


def build_corpus(n_synth: int, seed: int, real: list[Clip], teacher: bool,
                 log=print) -> list[Item]:
    t = _teacher() if teacher else None
    items: list[Item] = []
    rng = np.random.default_rng(seed)
    t0 = time.time()
    while len(items) < n_synth:
        u = espeak.random_utterance(rng)
        it = make_item(espeak.synthesize(u), f"espeak:{u.voice}", _settings(u), t)
        if it is not None:
            items.append(it)
        if len(items) % 200 == 0 and it is not None:
            log(f"  corpus: {len(items)}/{n_synth} espeak utterances ({time.time() - t0:.0f} s)")
    for c in real:
        # Real speech, in 4 s pieces so that the teacher sees each voice several times.
        step = 4 * 16000
        for s in range(0, max(1, len(c.audio) - step // 2), step):
            it = make_item(c.audio[s:s + step], f"real:{c.speaker}", None, t)
            if it is not None:
                items.append(it)
    return items


class Heads(nn.Module):
    def __init__(self, embed: int, teacher_dim: int):
        super().__init__()
        self.settings = nn.Linear(embed, len(SETTING_NAMES))
        self.measured = nn.Linear(embed, len(features.SUMMARY_NAMES))
        self.voice = nn.Linear(embed, teacher_dim) if teacher_dim else None


def _crop(item: Item, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    n = item.fbank.shape[0]
    s = int(rng.integers(0, n - CROP + 1))
    fb = item.fbank[s:s + CROP]
    meas = features.summary(item.e_db[s:s + CROP], item.f0[s:s + CROP])
    return fb, meas


def pretrain(cfg: EcapaConfig, items: list[Item], steps: int, batch: int, lr: float,
             seed: int, log=print) -> tuple[ECAPA_TDNN, np.ndarray, np.ndarray, dict]:
    """Train the encoder; returns (encoder, gcmvn_mean, gcmvn_std, report)."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    allfb = np.concatenate([it.fbank for it in items], axis=0).astype(np.float64)
    g_mean = allfb.mean(axis=0).astype(np.float32)
    g_std = np.maximum(allfb.std(axis=0), 1e-3).astype(np.float32)
    synth = [it for it in items if it.settings is not None]
    s_all = np.stack([it.settings for it in synth]) if synth else np.zeros((1, 4), np.float32)
    s_mu, s_sd = s_all.mean(0), s_all.std(0) + 1e-6
    m_all = np.stack([_crop(it, rng)[1] for it in items for _ in range(2)])
    m_mu, m_sd = m_all.mean(0), m_all.std(0) + 1e-6
    teacher_dim = 0 if items[0].voice is None else items[0].voice.shape[0]

    # Hold back 10% of the espeak items to report how well each target is predicted.
    order = rng.permutation(len(items))
    n_val = max(1, len(items) // 10)
    val_idx, train_idx = order[:n_val], order[n_val:]

    enc = ECAPA_TDNN(cfg)
    heads = Heads(cfg.embed_dim, teacher_dim)
    params = list(enc.parameters()) + list(heads.parameters())
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.1)
    gm, gs = torch.from_numpy(g_mean), torch.from_numpy(g_std)

    def batch_of(idx: np.ndarray):
        fbs, meas, sets, smask, voices = [], [], [], [], []
        for i in idx:
            it = items[i]
            fb, m = _crop(it, rng)
            fbs.append(fb)
            meas.append((m - m_mu) / m_sd)
            has = it.settings is not None
            sets.append((it.settings - s_mu) / s_sd if has else np.zeros(4, np.float32))
            smask.append(1.0 if has else 0.0)
            if teacher_dim:
                voices.append(it.voice)
        x = (torch.from_numpy(np.stack(fbs)) - gm) / gs
        out = (x, torch.from_numpy(np.stack(meas)).float(), torch.from_numpy(np.stack(sets)).float(),
               torch.tensor(smask))
        v = torch.from_numpy(np.stack(voices)) if teacher_dim else None
        return out + (v,)

    def losses(b):
        x, meas, sets, smask, v = b
        e = enc(x)
        l_meas = (heads.measured(e) - meas).pow(2).mean(0)
        l_set = ((heads.settings(e) - sets).pow(2) * smask[:, None]).sum(0) / smask.sum().clamp(min=1)
        l_voice = (1 - nn.functional.cosine_similarity(heads.voice(e), v, dim=1)).mean() \
            if heads.voice is not None else torch.zeros(())
        return l_meas, l_set, l_voice

    prog = Progress(steps, "prosody encoder", log=log)
    enc.train()
    for step in range(steps):
        b = batch_of(rng.choice(train_idx, size=batch))
        l_meas, l_set, l_voice = losses(b)
        loss = l_meas.mean() + l_set.mean() + l_voice
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step()
        prog.update(step + 1, loss=float(loss))
    prog.close()

    enc.eval()
    with torch.no_grad():
        vb = batch_of(val_idx)
        l_meas, l_set, l_voice = losses(vb)
    # Held-out R^2 = 1 - MSE / var (targets are standardised, so var = 1).
    report = {
        "items": len(items), "espeak": len(synth), "real": len(items) - len(synth),
        "steps": steps, "batch": batch, "lr": lr,
        "heldout_r2": {n: round(1 - float(v), 3) for n, v in
                       zip(features.SUMMARY_NAMES + SETTING_NAMES,
                           list(l_meas) + list(l_set))},
        "heldout_voice_cosine": round(1 - float(l_voice), 3) if teacher_dim else None,
    }
    for p in enc.parameters():
        p.requires_grad_(False)
    return enc, g_mean, g_std, report


def save_encoder(enc: ECAPA_TDNN, g_mean: np.ndarray, g_std: np.ndarray, cfg: EcapaConfig,
                 report: dict, path: str | Path) -> None:
    torch.save({"state_dict": enc.state_dict(), "gcmvn_mean": torch.from_numpy(g_mean),
                "gcmvn_std": torch.from_numpy(g_std), "config": cfg.__dict__,
                "report": report}, str(path))


def load_encoder(path: str | Path) -> tuple[ECAPA_TDNN, torch.Tensor, torch.Tensor, dict]:
    d = torch.load(str(path), map_location="cpu", weights_only=True)
    cfg = EcapaConfig(**d["config"])
    enc = ECAPA_TDNN(cfg)
    enc.load_state_dict(d["state_dict"])
    enc.eval()
    return enc, d["gcmvn_mean"], d["gcmvn_std"], d["report"]


def report_json(report: dict) -> str:
    return json.dumps(report, indent=2)
