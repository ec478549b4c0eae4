"""`python -m s2m_export evaluate`: sample a model on the validation clips and on speech it
never saw, and compare with real motion. Writes `metrics.json`, `metrics.md` (tables) and
`metrics.png` to `--out`.

Split (`--split`, as `train`'s; `eval_split`, recorded as `split` in metrics.json and in
metrics.md): by default each speaker's longest clip is held out (`windows.split`) and the
rows below marked `val` are those clips; with `--split beat2-csv` they are BEAT2's
train_test_split.csv `test` takes (what published BEAT2 numbers use; `--eval-on val`: its
`val` takes), and its `train` takes are the training split (FGD's autoencoder, the fidelity's
train rows, the real-motion envelope and the real clips' energy-speed r).

Sampling uses the PyTorch reference (the Rust CLI computes the same numbers to 1e-4, see
tests/README.md). Rows:
- validation clips (held back from training, speakers it trained on): K samples each
  (default 8) - Var, MaxV, FGD, beat alignment and the realism statistics, against the same
  clip's real motion;
- unseen speech: espeak-ng renditions of the same sentences in a calm and an excited style
  (quieter/slower/lower vs louder/faster/higher) in three voices, the first 8 s of each, plus
  any `--wav` file - against the envelope (min..max) of the real clips, and calm vs excited vs
  the null condition (prosody zeroed, the unconditional model alone) for style response;
- speech-energy vs motion-speed correlation, frame level, against a shuffled-audio control
  (each motion paired with every other clip's audio);
- low-noise fidelity: the denoiser's x0 error on real clips noised to t = 1, 100, 300, 900 against
  the error of returning x_t unchanged, and the hand speed of its x0 relative to the clip's. A
  denoiser that generalises beats the copy at every t; one that has memorised its few training
  windows recalls them from x_t even at t = 900 (train rows far below the copy) and returns a
  blend of them for clips it never saw, whatever x_t holds, which is what caps a sample's energy;
- windowed generation (`--window-frames W`, off by default): the validation clips again, cut
  into windows of W frames overlapping by `--overlap-frames` with a `--crossfade-frames`
  crossfade, sampled by `s2m_export.windowed` (the PyTorch reference of the Rust windowed
  sampler, portable noise) - the same metrics as the whole-clip rows beside them, and the snap
  ratio over the whole motion and at the seams' handovers (`windowed.Seam.jumps`), with the
  whole-clip samples' ratio at the same frames as the control.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .. import audio as audio_io
from .. import frame_features as ff
from .. import windowed as wnd
from ..data import espeak, windows as win
from ..data.clip import Clip
from ..diffusion import Schedule, q_sample, sample
from ..export import S2MModel, load, weights_digest
from ..mdm import guided
from ..train.denoiser import TrainConfig, embed, training_clips
from ..train.run import Split, add_split_args, resolve_split
from . import autoencoder as aem
from . import metrics as M

SENTENCES = [
    "I never thought it would happen to us, but here we are, and we have to decide today.",
    "Listen to me, this is the most important thing I will tell you all week.",
    "We walked along the river and talked about music, science and the history of the city.",
]
VOICES = espeak.EVAL_VOICES  # voices the denoiser never heard
# The unseen inputs' noise seeds: 1000 + voice (renditions), 2000 + voice (null), 3000 (--wav),
# each moved by this times --seed, so that --seed 0 keeps its draws and other seeds give new ones.
UNSEEN_SEED_STRIDE = 10_000
UNSEEN_FRAMES = 240  # 8 s of each rendition (the calm one is cut, the excited one covers more text)
STYLES = {  # espeak-ng settings: (rate wpm, pitch 0-99, amplitude 0-200)
    "calm": (120, 30, 50),
    "excited": (230, 75, 190),
}


@dataclass
class EvalConfig:
    sampler: str = "ddim"
    steps: int = 50
    eta: float = 0.0
    guidance: float = 2.5
    samples: int = 8
    seed: int = 0
    ae_steps: int = 600
    min_clip_frames: int = 0  # the training run's --min-clip-frames (fidelity's train rows)
    voices: tuple[str, ...] = tuple(VOICES)  # the unseen renditions' espeak-ng voices
    text: str = " ".join(SENTENCES)  # what they read
    window: int = 0  # windowed rows: frames per window (0: none)
    overlap: int = wnd.DEFAULT_OVERLAP  # frames shared with the previous window
    crossfade: int = -1  # frames of crossfade (-1: windowed.default_crossfade(overlap))


def prosody_of(model: S2MModel, a16: np.ndarray) -> torch.Tensor:
    """The model's prosody vector of 16 kHz audio (the same function training embeds with)."""
    return embed(model.prosody_encoder, model.gcmvn_mean, model.gcmvn_std, a16)


def condition_of(model: S2MModel, a16: np.ndarray, frames: int
                 ) -> tuple[torch.Tensor, np.ndarray | None]:
    """The prosody vector and (models with frame features) the [frames, frame_dim] features of
    a window of `frames` frames, from exactly those frames' samples of `a16`."""
    return ff.of_audio(model, a16, frames)


@torch.no_grad()
def generate(model: S2MModel, e: torch.Tensor | None, frames: int, ec: EvalConfig,
             seed: int, feats: np.ndarray | None = None) -> np.ndarray:
    """K samples [K, frames, 129] in radians. `e=None`: the null condition (prosody and frame
    features zeroed, i.e. the unconditional model alone). `feats` [frames, frame_dim]: the
    window's frame features (a model with frame features needs them unless e is None)."""
    dc = model.cfg.diffusion
    sched = Schedule.make(f"ddim{ec.steps}" if ec.sampler == "ddim" else str(ec.steps),
                          steps=dc.steps, s=dc.cosine_s, max_beta=dc.max_beta)
    k = ec.samples
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn((k, sched.num_steps + 1, frames, model.cfg.motion.dim), generator=g)
    den = model.denoiser
    fd = model.cfg.denoiser.frame_dim
    fr = None
    if fd:
        f = np.zeros((frames, fd), np.float32) if feats is None else feats
        if e is not None and feats is None:
            raise ValueError("a model with frame features needs the window's features")
        fr = torch.from_numpy(np.ascontiguousarray(f)).unsqueeze(0).expand(k, -1, -1)
    if e is None:
        pros = torch.zeros(k, model.cfg.denoiser.prosody_dim)

        def fn(x, t):
            return den(x, t, pros, uncond=True, frames=fr)
    else:
        pros = e.unsqueeze(0).expand(k, -1)

        def fn(x, t):
            return guided(den, x, t, pros, ec.guidance, frames=fr)

    x0 = sample(fn, sched, noise, sampler=ec.sampler, eta=ec.eta)
    return (x0 * model.motion_std + model.motion_mean).numpy()


FIDELITY_T = (1, 100, 300, 900)
FIDELITY_FRAMES = 150


@torch.no_grad()
def low_noise_fidelity(model: S2MModel, clips: list[Clip], seed: int) -> dict:
    """Mean over `clips` (their first FIDELITY_FRAMES frames, conditioned on their own speech)
    of: x0 MSE (normalised units), the MSE of x_t itself, and hand speed of x0 / real."""
    dc = model.cfg.diffusion
    sched = Schedule.make(str(dc.steps), steps=dc.steps, s=dc.cosine_s, max_beta=dc.max_beta)
    g = torch.Generator().manual_seed(seed)
    out = {}
    for t in FIDELITY_T:
        mse, copy, ratio = [], [], []
        for c in clips:
            n = min(c.frames, FIDELITY_FRAMES, model.cfg.motion.max_frames)
            real = c.motion[:n]
            x0 = ((torch.from_numpy(real) - model.motion_mean) / model.motion_std).unsqueeze(0)
            tt = torch.tensor([t])
            x_t = q_sample(sched, x0, tt, torch.randn(x0.shape, generator=g))
            e, f = condition_of(model, c.audio_span(0, n), n)
            kw = {} if f is None else {"frames": torch.from_numpy(f).unsqueeze(0)}
            hat = model.denoiser(x_t, tt, e.unsqueeze(0), uncond=False, **kw)
            mse.append(float((hat - x0).pow(2).mean()))
            copy.append(float((x_t - x0).pow(2).mean()))
            m = (hat[0] * model.motion_std + model.motion_mean).numpy()
            ratio.append(M.part_stats(m)["hands"]["speed"] / M.part_stats(real)["hands"]["speed"])
        out[str(t)] = {"mse": float(np.mean(mse)), "copy_mse": float(np.mean(copy)),
                       "hand_speed_ratio": float(np.mean(ratio))}
    return out


def fidelity_rows(model: S2MModel, train: list[Clip], val: list[Clip], ec: EvalConfig,
                  log=print) -> dict:
    """Low-noise fidelity of the validation clips and of the clips the denoiser trained on:
    the training split less those `train --min-clip-frames` left out of its windows
    (`ec.min_clip_frames`; the encoder and the FGD autoencoder still see them)."""
    seen = training_clips(train, TrainConfig(min_clip_frames=ec.min_clip_frames), log=log)
    return {"train": low_noise_fidelity(model, seen, ec.seed),
            "validation": low_noise_fidelity(model, val, ec.seed)}


EVAL_ON = ("test", "val")  # `--eval-on` (beat2-csv): which of the csv's takes are scored


@dataclass
class EvalSplit:
    """The clips `evaluate` and `timing` use (`eval_split`)."""
    train: list[Clip]  # the training split: FGD's autoencoder, fidelity's train rows
    held: list[Clip]  # the clips scored (the `val ...` rows)
    reference: list[Clip]  # the real-motion envelope and the real clips' energy-speed r
    info: dict  # metrics.json / timing.json `split`


def eval_split(clips: list[Clip], split: Split | None = None, eval_on: str | None = None
               ) -> EvalSplit:
    """The evaluation's clips under `split` (`train.run.resolve_split`; None: the default).
    longest (default): train and validation as `windows.split`, the envelope over every loaded
    clip (as always). beat2-csv: the csv's `eval_on` takes (default `test`) are scored, its
    `train` takes are the training split and the envelope; `val` (when not scored) and
    `additional` takes are not used."""
    if split is None or split.method == "longest":
        if eval_on:
            raise ValueError("--eval-on needs --split beat2-csv (the default split holds out "
                             "each speaker's longest clip)")
        train, val = (split.parts["train"], split.parts["val"]) if split else win.split(clips)
        info = {"method": "longest", "description": "each speaker's longest clip of >= 5 s "
                "held out (windows.split)", "evaluated": "validation",
                "train": _names(train), "held_out": _names(val)}
        return EvalSplit(train, val, clips, info)
    on = eval_on or "test"
    if on not in EVAL_ON:
        raise ValueError(f"unknown --eval-on {on!r} ({', '.join(EVAL_ON)})")
    where = " + ".join(map(str, split.files))
    held = split.parts[on]
    if not held:
        raise ValueError(f"{where}: no loaded clip is a `{on}` take (--eval-on {on})")
    info = {"method": "beat2-csv", "csv": [str(f) for f in split.files], "evaluated": on,
            "description": f"BEAT2 train_test_split.csv: its {on} takes scored, its train "
            "takes the training split and envelope",
            "counts": {k: len(v) for k, v in split.parts.items()},
            "train": _names(split.parts["train"]), "held_out": _names(held)}
    return EvalSplit(split.parts["train"], held, split.parts["train"], info)


def _names(clips: list[Clip]) -> list[str]:
    return [f"{c.speaker}/{c.name}" for c in clips]


def split_line(info: dict | None) -> str:
    """metrics.md's / timing.md's sentence on the split (results from before it: none)."""
    if not info:
        return ""
    n = len(info["train"])
    if info["method"] == "longest":
        return (f"Split: longest (each speaker's longest clip of >= 5 s held out): "
                f"{len(info['held_out'])} validation clip(s), {n} training clip(s).")
    return (f"Split: beat2-csv ({', '.join(info['csv'])}): the `val` rows are its "
            f"{len(info['held_out'])} `{info['evaluated']}` take(s); its {n} `train` take(s) "
            "are the training split.")


def add_eval_split_args(p) -> None:
    """`--split`, `--split-csv` (as train's) and `--eval-on`, for evaluate and timing."""
    add_split_args(p, "which clips are scored: longest (default: each speaker's longest clip of "
                      ">= 5 s, the clips `train` validates on) or beat2-csv (BEAT2's "
                      "train_test_split.csv: its test takes are scored, its train takes are "
                      "the training split; every loaded clip must be listed)")
    p.add_argument("--eval-on", default=None, choices=EVAL_ON,
                   help="with --split beat2-csv: score the csv's test takes (default; what "
                        "published BEAT2 numbers use) or its val takes")


def split_of_args(a, clips: list[Clip]) -> EvalSplit:
    """`eval_split` of the `add_eval_split_args` flags."""
    return eval_split(clips, resolve_split(a, clips), getattr(a, "eval_on", None))


def render_style(style: str, text: str, voice: str = "en-us+m3") -> np.ndarray:
    rate, pitch, amp = STYLES[style]
    lang, variant = voice.split("+")
    u = espeak.Utterance(text=text, lang=lang, variant=variant, rate=rate, pitch=pitch,
                         amplitude=amp, gap=0 if style == "excited" else 4)
    return espeak.synthesize(u)


def _mean_stats(motions: list[np.ndarray]) -> dict:
    st = [M.part_stats(m) for m in motions]
    return {p: {k: float(np.nanmean([s[p][k] for s in st])) for k in st[0][p]} for p in st[0]}


def evaluate(model_path: str, clips: list[Clip], ec: EvalConfig, out: Path, log=print,
             extra_wavs: list[str] | None = None, split: EvalSplit | None = None) -> dict:
    """`split`: which clips are scored and trained the FGD autoencoder (`eval_split`; None:
    the default split of `clips`)."""
    t0 = time.time()
    sp = split or eval_split(clips)
    model = load(model_path)
    max_frames = model.cfg.motion.max_frames
    train, val = sp.train, sp.held
    if not val:
        raise ValueError("no validation clips (a speaker with two or more clips is needed)")
    real_long = [c for c in sp.reference if c.seconds >= 5]
    out.mkdir(parents=True, exist_ok=True)
    mean = model.motion_mean.numpy()
    std = model.motion_std.numpy()

    # Motion autoencoder for FGD, on the training split (normalised like the denoiser's x0).
    tw = aem.windows_of([(c.motion - mean) / std for c in train], stride=4)
    ae = aem.train_ae(tw, steps=ec.ae_steps, seed=ec.seed, log=log)

    def codes(motions):
        return aem.codes(ae, aem.windows_of([(m - mean) / std for m in motions], stride=8))

    rows: dict[str, dict] = {}
    gen_val: list[np.ndarray] = []
    real_val: list[np.ndarray] = []
    per_input: list[np.ndarray] = []
    for i, c in enumerate(val):
        n = min(c.frames, max_frames)
        e, f = condition_of(model, c.audio_span(0, n), n)
        s = generate(model, e, n, ec, ec.seed + i, f)
        per_input.append(s)
        gen_val += list(s)
        real = c.motion[:n]
        real_val.append(real)
        rows[f"val {c.speaker}/{c.name}"] = {
            "generated": _mean_stats(list(s)), "real": M.part_stats(real),
            "beat_align": float(np.nanmean([M.beat_align(c.audio_span(0, n), m) for m in s])),
            "beat_align_real": M.beat_align(c.audio_span(0, n), real),
        }
        log(f"  {c.speaker}/{c.name}: {_val_line(rows, c)} ({time.time() - t0:.0f} s)")

    # Unseen speech: calm vs excited vs the null condition, at one length (UNSEEN_FRAMES) so
    # that length cannot stand in for style; three voices it never heard.
    style_rows: dict[str, dict] = {}
    per_voice: dict[str, dict[str, dict]] = {style: {} for style in STYLES}
    unseen_motions: dict[str, list[np.ndarray]] = {"calm": [], "excited": [], "null": []}
    unseen_audio: list[tuple[np.ndarray, np.ndarray]] = []
    n = min(UNSEEN_FRAMES, max_frames)
    base = UNSEEN_SEED_STRIDE * ec.seed
    for j, voice in enumerate(ec.voices):
        for style in STYLES:
            a = render_style(style, ec.text, voice)[: n * 16000 // 30]
            e, f = condition_of(model, a, n)
            s = generate(model, e, n, ec, 1000 + j + base, f)
            unseen_motions[style] += list(s)
            unseen_audio += [(a, m) for m in s]
            per_voice[style][voice] = _mean_stats(list(s))
        unseen_motions["null"] += list(generate(model, None, n, ec, 2000 + j + base))
    for name, ms in unseen_motions.items():
        style_rows[name] = _mean_stats(ms)
    for w in extra_wavs or []:
        a, sr = audio_io.read_wav(w)
        a = audio_io.resample_to_16k(a, sr)
        n = min(len(a) * 30 // 16000, max_frames)
        e, f = condition_of(model, a, n)
        s = generate(model, e, n, ec, 3000 + base, f)
        style_rows[Path(w).name] = _mean_stats(list(s))
    log(f"  unseen speech done ({time.time() - t0:.0f} s)")

    envelope = {p: {k: [float(min(M.part_stats(c.motion)[p][k] for c in real_long)),
                        float(max(M.part_stats(c.motion)[p][k] for c in real_long))]
                    for k in ("speed", "range", "jitter", "autocorr5")} for p in M.PARTS}

    # Frame-level speech energy vs motion speed, against shuffled audio.
    pairs = [(val[i].audio_span(0, per_input[i].shape[1]), m)
             for i in range(len(val)) for m in per_input[i]] + unseen_audio
    r = [M.energy_speed_corr(a, m) for a, m in pairs]
    shuffled = []
    for i, (_, m) in enumerate(pairs):
        for j, (a2, m2) in enumerate(pairs):
            if j == i or len(a2) * 30 // 16000 < m.shape[0]:
                continue
            shuffled.append(M.energy_speed_corr(a2[: m.shape[0] * 16000 // 30], m))
    real_r = [M.energy_speed_corr(c.audio, c.motion) for c in real_long]
    real_shuf = [M.energy_speed_corr(c2.audio[: c.frames * 16000 // 30], c.motion)
                 for c in real_long for c2 in real_long if c2 is not c and c2.frames >= c.frames]

    summary = {
        "FGD": M.fgd(codes(real_val), codes(gen_val)),
        "FGD_real_train_vs_val": M.fgd(codes(real_val), codes([c.motion for c in train])),
        "Var": M.sample_variance(per_input),
        "MaxV": M.max_v(gen_val),
        "MaxV_real": M.max_v(real_val),
        "beat_align": float(np.nanmean([rows[k]["beat_align"] for k in rows])),
        "beat_align_real": float(np.nanmean([rows[k]["beat_align_real"] for k in rows])),
        "energy_speed_r": float(np.nanmean(r)),
        "energy_speed_r_shuffled": [float(np.nanmean(shuffled)), float(np.nanstd(shuffled))],
        "energy_speed_r_real": float(np.nanmean(real_r)),
        "energy_speed_r_real_shuffled": [float(np.nanmean(real_shuf)), float(np.nanstd(real_shuf))],
    }
    fidelity = fidelity_rows(model, train, val, ec, log)
    result = {"model": model_path, "model_weights_sha256": weights_digest(model_path),
              "config": ec.__dict__, "split": sp.info, "summary": summary, "validation": rows,
              "unseen": style_rows, "unseen_per_voice": per_voice, "real_envelope": envelope,
              "fidelity": fidelity}
    if ec.window:
        # Last, so that every number above is the same with windowed rows on or off.
        result["windowed"] = windowed_section(model, val, ec, per_input, codes, real_val, log)
        log(f"  windowed done ({time.time() - t0:.0f} s)")
    result["minutes"] = round((time.time() - t0) / 60, 1)
    (out / "metrics.json").write_text(json.dumps(result, indent=2))
    (out / "metrics.md").write_text(markdown(result))
    plot(result, out / "metrics.png")
    return result


def crossfade_of(ec: EvalConfig) -> int:
    """The crossfade in frames: `ec.crossfade`, or `windowed.default_crossfade` (the CLI's)."""
    return ec.crossfade if ec.crossfade >= 0 else wnd.default_crossfade(ec.overlap)


def windowed_section(model: S2MModel, val: list[Clip], ec: EvalConfig,
                     whole: list[np.ndarray], codes, real_val: list[np.ndarray],
                     log=print) -> dict:
    """The validation clips generated in windows of `ec.window` frames (module docstring):
    per clip and in summary, the whole-clip metrics of the windowed samples, and the snap
    ratio over all jumps and at the seams' handovers, each beside the whole-clip samples'
    (`whole[i]`: clip i's [K, n, 129]; `codes` the FGD autoencoder's; `real_val` the clips'
    real motion). Clip i uses seed `ec.seed + i` as its whole-clip row does (another draw:
    portable noise, window k moved by `windowed.WINDOW_SEED_STRIDE`)."""
    c = crossfade_of(ec)
    w, o, c = wnd.resolve(model.cfg.motion.max_frames, ec.window, ec.overlap, c)
    rows: dict[str, dict] = {}
    gen: list[np.ndarray] = []
    per_input: list[np.ndarray] = []
    pairs: list[tuple[np.ndarray, np.ndarray]] = []
    snaps = {"windowed": [], "whole": []}
    seam = {"windowed": [], "whole": []}
    for i, clip in enumerate(val):
        n = whole[i].shape[1]
        a = clip.audio_span(0, n)
        run = wnd.generate(model, a, sampler=ec.sampler, steps=ec.steps, eta=ec.eta,
                           guidance=ec.guidance, seed=ec.seed + i, num_samples=ec.samples,
                           window=w, overlap=o, crossfade=c)
        s = run.motion
        per_input.append(s)
        gen += list(s)
        pairs += [(a, m) for m in s]
        jumps = [j for sm in run.seams for j in sm.jumps]
        row = {"windows": len(run.spans), "seams": len(run.seams)}
        for name, ms in (("windowed", s), ("whole", whole[i])):
            sn = [M.snap_ratio(m) for m in ms]
            sj = [M.snap_ratio_at(m, jumps) for m in ms] if jumps else [float("nan")]
            snaps[name] += sn
            seam[name] += sj
            row[name] = {"snap_ratio": float(np.mean(sn)), "worst_snap": float(np.max(sn)),
                         "seam_jump": float(np.mean(sj)), "worst_seam_jump": float(np.max(sj))}
        row["generated"] = _mean_stats(list(s))
        row["beat_align"] = float(np.nanmean([M.beat_align(a, m) for m in s]))
        rows[f"val {clip.speaker}/{clip.name}"] = row
        log(f"  windowed {clip.speaker}/{clip.name}: {len(run.spans)} windows, worst seam jump "
            f"{row['windowed']['worst_seam_jump']:.1f}x (whole clip at the same frames "
            f"{row['whole']['worst_seam_jump']:.1f}x)")
    if not any(r["seams"] for r in rows.values()):
        log(f"  windowed: no validation clip is longer than {w} frames, so no seam was measured")

    def stats(name):
        sj = np.asarray(seam[name], dtype=np.float64)
        some = bool((~np.isnan(sj)).any())  # nan: a clip that fits one window has no seam
        return {"snap_ratio": float(np.mean(snaps[name])), "worst_snap": float(np.max(snaps[name])),
                "seam_jump": float(np.nanmean(sj)) if some else float("nan"),
                "worst_seam_jump": float(np.nanmax(sj)) if some else float("nan")}

    summary = {
        "FGD": M.fgd(codes(real_val), codes(gen)),
        "Var": M.sample_variance(per_input),
        "MaxV": M.max_v(gen),
        "beat_align": float(np.nanmean([r["beat_align"] for r in rows.values()])),
        "energy_speed_r": float(np.nanmean([M.energy_speed_corr(a, m) for a, m in pairs])),
        **stats("windowed"),
    }
    # The summary's energy_speed_r also pools the unseen speech: here the validation clips only.
    whole_r = [M.energy_speed_corr(a, m) for (a, _), m in
               zip(pairs, (m for s in whole for m in s))]
    return {"window": w, "overlap": o, "crossfade": c, "summary": summary,
            "whole_clip": {"energy_speed_r": float(np.nanmean(whole_r)), **stats("whole")},
            "validation": rows}


def _val_line(rows, c) -> str:
    r = rows[f"val {c.speaker}/{c.name}"]
    g, re = r["generated"], r["real"]
    return (f"hand speed {g['hands']['speed']:.3f} vs real {re['hands']['speed']:.3f}, "
            f"body ac5 {g['body']['autocorr5']:.2f}, hands ac5 {g['hands']['autocorr5']:.2f}")


def _fmt(v) -> str:
    if isinstance(v, list):
        return f"{v[0]:.3f} ± {v[1]:.3f}"
    if isinstance(v, float) and (math.isnan(v)):
        return "n/a"
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def markdown(res: dict) -> str:
    ec = res["config"]
    lines = [f"Sampler {ec['sampler']}-{ec['steps']} (eta {ec['eta']}), guidance {ec['guidance']}, "
             f"{ec['samples']} samples per input, seed {ec['seed']}.", ""]
    if res.get("split"):
        lines += [split_line(res["split"]), ""]
    lines += ["| metric | value |", "|---|---:|"]
    lines += [f"| {k} | {_fmt(v)} |" for k, v in res["summary"].items()]
    lines += ["", "| input | part | speed gen / real (rad/s, 5-frame smoothed) | range gen / real "
              "(rad) | jitter gen / real | autocorr lag 5 gen / real |", "|---|---|---|---|---|---|"]
    for name, r in res["validation"].items():
        for p in ("body", "hands"):
            g, re = r["generated"][p], r["real"][p]
            lines.append(f"| {name} | {p} | {g['speed']:.3f} / {re['speed']:.3f} | "
                         f"{g['range']:.3f} / {re['range']:.3f} | {g['jitter']:.2f} / "
                         f"{re['jitter']:.2f} | {g['autocorr5']:.2f} / {re['autocorr5']:.2f} |")
    env = res["real_envelope"]
    lines += ["", "| unseen speech | part | speed | range | jitter | autocorr lag 5 |",
              "|---|---|---|---|---|---|"]
    for p in ("body", "hands"):
        e = env[p]
        lines.append(f"| real clips (min..max) | {p} | {e['speed'][0]:.3f}..{e['speed'][1]:.3f} | "
                     f"{e['range'][0]:.3f}..{e['range'][1]:.3f} | {e['jitter'][0]:.2f}.."
                     f"{e['jitter'][1]:.2f} | {e['autocorr5'][0]:.2f}..{e['autocorr5'][1]:.2f} |")
    for name, st in res["unseen"].items():
        for p in ("body", "hands"):
            g = st[p]
            lines.append(f"| {name} | {p} | {g['speed']:.3f} | {g['range']:.3f} | "
                         f"{g['jitter']:.2f} | {g['autocorr5']:.2f} |")
    if "unseen_per_voice" in res:
        lines += ["", "Per voice (the calm and excited rows above are these voices' means; "
                  "speed in rad/s, range in rad):", "",
                  "| voice | calm body / hands speed | calm hand range | excited body / hands "
                  "speed | excited hand range |", "|---|---|---:|---|---:|"]
        pv = res["unseen_per_voice"]
        for voice in pv.get("calm", {}):
            c, x = pv["calm"][voice], pv["excited"][voice]
            lines.append(f"| {voice} | {c['body']['speed']:.3f} / {c['hands']['speed']:.3f} | "
                         f"{c['hands']['range']:.3f} | {x['body']['speed']:.3f} / "
                         f"{x['hands']['speed']:.3f} | {x['hands']['range']:.3f} |")
    if "fidelity" in res:
        lines += ["", f"Low-noise fidelity (first {FIDELITY_FRAMES} frames of each clip, "
                  "conditioned on its own speech):", "",
                  "| clips | t | x0 MSE | MSE of x_t (copy) | hand speed x0 / real |",
                  "|---|---:|---:|---:|---:|"]
        for split, per_t in res["fidelity"].items():
            for t, f in per_t.items():
                lines.append(f"| {split} | {t} | {f['mse']:.3f} | {f['copy_mse']:.3f} | "
                             f"{f['hand_speed_ratio']:.2f} |")
    if "windowed" in res:
        lines += windowed_markdown(res)
    return "\n".join(lines) + "\n"


def windowed_markdown(res: dict) -> list[str]:
    """The windowed rows beside the whole-clip ones (`windowed_section`)."""
    wd = res["windowed"]
    s, whole = wd["summary"], {**res["summary"], **wd["whole_clip"]}
    lines = ["", f"Windowed generation of the validation clips (windows of {wd['window']} frames, "
             f"overlap {wd['overlap']}, crossfade {wd['crossfade']}; `s2m_export.windowed`, "
             "the reference of the Rust windowed sampler, portable noise). Snap: the worst "
             "one-frame jump over its ±15-frame median (mean over samples); seam jump: the same "
             "at the seams' handovers only, the whole-clip column at the same frames:", "",
             "| metric | windowed | whole clip |", "|---|---:|---:|"]
    lines += [f"| {k} | {_fmt(v)} | {_fmt(whole.get(k, float('nan')))} |" for k, v in s.items()]
    lines += ["", "| input | windows | snap windowed / whole | seam jump windowed / whole | "
              "hand speed windowed / whole |", "|---|---:|---|---|---|"]
    for name, r in wd["validation"].items():
        g = res["validation"].get(name, {}).get("generated", {}).get("hands", {})
        lines.append(f"| {name} | {r['windows']} | {r['windowed']['snap_ratio']:.1f} / "
                     f"{r['whole']['snap_ratio']:.1f} | {_fmt(r['windowed']['seam_jump'])} / "
                     f"{_fmt(r['whole']['seam_jump'])} | {r['generated']['hands']['speed']:.3f} / "
                     f"{_fmt(g.get('speed', float('nan')))} |")
    return lines


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = ("speed", "range", "jitter", "autocorr5")
    fig, axes = plt.subplots(2, 4, figsize=(14, 6))
    env = res["real_envelope"]
    for pi, p in enumerate(("body", "hands")):
        for ki, k in enumerate(keys):
            ax = axes[pi][ki]
            names, gen, real = [], [], []
            for name, r in res["validation"].items():
                names.append(name.split("/")[0].replace("val ", ""))
                gen.append(r["generated"][p][k])
                real.append(r["real"][p][k])
            for name, st in res["unseen"].items():
                names.append(name[:10])
                gen.append(st[p][k])
                real.append(float("nan"))
            x = np.arange(len(names))
            ax.bar(x - 0.2, gen, 0.4, label="generated")
            ax.bar(x + 0.2, real, 0.4, label="real (same clip)")
            ax.axhspan(env[p][k][0], env[p][k][1], color="gray", alpha=0.15, label="real envelope")
            ax.set_xticks(x, names, rotation=45, ha="right", fontsize=7)
            ax.set_title(f"{p} {k}", fontsize=9)
            if pi == 0 and ki == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def add_parser(sub) -> None:
    e = sub.add_parser("evaluate", help="metrics of a model on validation and unseen speech")
    e.add_argument("--model", required=True)
    e.add_argument("--talkshow", action="append", default=[], metavar="DIR")
    e.add_argument("--beat2", action="append", default=[], metavar="DIR")
    add_eval_split_args(e)
    e.add_argument("--wav", action="append", default=[], help="extra unseen speech files")
    e.add_argument("--out", required=True)
    e.add_argument("--sampler", default="ddim", choices=["ddim", "ddpm"])
    e.add_argument("--steps", type=int, default=50)
    e.add_argument("--eta", type=float, default=0.0)
    e.add_argument("--guidance", type=float, default=2.5)
    e.add_argument("--samples", type=int, default=8)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--ae-steps", type=int, default=600)
    e.add_argument("--threads", type=int, default=0)
    e.add_argument("--min-clip-frames", type=int, default=0,
                   help="the training run's --min-clip-frames: the low-noise fidelity's train "
                        "rows leave out the clips it left out")
    e.add_argument("--voices", default=",".join(VOICES),
                   help="comma-separated espeak-ng voices (LANG+VARIANT) of the unseen calm "
                        "and excited renditions (default: the three the denoiser never heard)")
    e.add_argument("--text", default=" ".join(SENTENCES), help="what the renditions read")
    e.add_argument("--window-frames", type=int, default=0,
                   help="also generate the validation clips in windows of this many frames "
                        "(shorter than the clips, so seams occur) and report them beside the "
                        "whole-clip rows (0: off)")
    e.add_argument("--overlap-frames", type=int, default=wnd.DEFAULT_OVERLAP,
                   help="frames each window shares with the previous one")
    e.add_argument("--crossfade-frames", type=int, default=-1,
                   help="frames of crossfade at each seam (default: s2m generate's, "
                        "min(15, overlap // 2))")
    e.set_defaults(fn=_cmd)


def _cmd(a) -> int:
    from ..train.run import load_sources

    if a.threads:
        torch.set_num_threads(a.threads)
    ec = EvalConfig(sampler=a.sampler, steps=a.steps, eta=a.eta, guidance=a.guidance,
                    samples=a.samples, seed=a.seed, ae_steps=a.ae_steps,
                    min_clip_frames=a.min_clip_frames,
                    voices=tuple(v for v in a.voices.split(",") if v), text=a.text,
                    window=a.window_frames, overlap=a.overlap_frames,
                    crossfade=a.crossfade_frames)
    bad = [v for v in ec.voices if v.count("+") != 1 or not all(v.split("+"))]
    if not ec.voices or bad:
        raise SystemExit(f"evaluate: --voices needs LANG+VARIANT names (e.g. en-us+m3), got "
                         f"{a.voices!r}")
    if not ec.text.strip():
        raise SystemExit("evaluate: --text is empty")
    if ec.window:
        try:
            wnd.resolve(load(a.model).cfg.motion.max_frames, ec.window, ec.overlap,
                        crossfade_of(ec))
        except ValueError as err:
            raise SystemExit(f"evaluate: --window-frames/--overlap-frames/--crossfade-frames: "
                             f"{err}")
    clips = load_sources(a.talkshow, a.beat2)
    split = split_of_args(a, clips)
    import sys

    print(split_line(split.info), file=sys.stderr)
    res = evaluate(a.model, clips, ec, Path(a.out), log=lambda m: print(m, file=sys.stderr),
                   extra_wavs=a.wav, split=split)
    print(markdown(res))
    return 0


def compare_table(named: list[tuple[str, dict]]) -> str:
    """One row per evaluated run: FGD, Var, MaxV, beat alignment, the generated/real ratios of
    speed and jitter on the validation clips (worst clip for jitter), and the hand speed of the
    calm / excited / null unseen inputs (style response)."""
    lines = ["| run | FGD | Var | MaxV | beat align | body speed gen/real | hand speed gen/real |"
             " worst jitter gen/real | hands autocorr5 | hand speed calm / excited / null |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for label, res in named:
        s = res["summary"]
        v = list(res["validation"].values())
        ratio = {p: float(np.mean([r["generated"][p]["speed"] / r["real"][p]["speed"] for r in v]))
                 for p in ("body", "hands")}
        jitter = max(r["generated"][p]["jitter"] / r["real"][p]["jitter"] for r in v
                     for p in ("body", "hands"))
        ac = float(np.mean([r["generated"]["hands"]["autocorr5"] for r in v]))
        u = res.get("unseen", {})
        style = " / ".join(f"{u[k]['hands']['speed']:.3f}" if k in u else "-"
                           for k in ("calm", "excited", "null"))
        lines.append(f"| {label} | {s['FGD']:.2f} | {s['Var']:.4f} | {s['MaxV']:.4f} | "
                     f"{s['beat_align']:.3f} | {ratio['body']:.2f} | {ratio['hands']:.2f} | "
                     f"{jitter:.2f} | {ac:.2f} | {style} |")
    timed = [(label, res["timing"]) for label, res in named if res.get("timing")]
    if timed:
        lines += ["", "| run | timing gap: validation mean (min) | timing gap: real speech | "
                  "worst snap | prominent beat align | body autocorr5 |",
                  "|---|---|---:|---:|---:|---:|"]
        for label, t in timed:
            s = t["summary"]
            body_ac = float(np.mean([r["generated"]["body"]["autocorr5"]
                                     for r in dict(named)[label]["validation"].values()]))
            lines.append(f"| {label} | {s['timing_gap_validation']:+.3f} "
                         f"({s['timing_gap_validation_min']:+.3f}) | {s['timing_gap_speech']:+.3f} | "
                         f"{s['worst_snap']:.1f} | {s['beat_align_prominent']:.3f} | {body_ac:.2f} |")
        s = timed[0][1]["summary"]
        lines += ["", f"Real clips: timing r {s['real_r_mean']:+.3f} (mean), worst snap "
                  f"{s['real_worst_snap']:.1f}, prominent beat align "
                  f"{s['real_beat_align_prominent']:.3f} against "
                  f"{s['real_beat_align_prominent_shuffled_audio']:.3f} with shuffled speech."]
    return "\n".join(lines) + "\n"


def add_compare_parser(sub) -> None:
    c = sub.add_parser("compare", help="one table from several evaluate runs")
    c.add_argument("runs", nargs="+", metavar="LABEL=DIR",
                   help="a label and the --out folder of an evaluate run")
    c.add_argument("-o", "--output", default=None, help="also write the table here")
    c.set_defaults(fn=_cmd_compare)


def _cmd_compare(a) -> int:
    named = []
    for spec in a.runs:
        label, _, d = spec.partition("=")
        res = json.loads((Path(d) / "metrics.json").read_text())
        if (Path(d) / "timing.json").is_file():
            res["timing"] = json.loads((Path(d) / "timing.json").read_text())
        named.append((label, res))
    t = compare_table(named)
    if a.output:
        Path(a.output).write_text(t)
    print(t)
    return 0
