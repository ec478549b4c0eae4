"""`python -m s2m_export timing`: does the motion follow the speech's timing, and does it snap?
Writes `timing.json` and `timing.md` to `--out`.

Definitions (the frame-conditioning issue; `metrics.py` holds the functions):
- timing gap: for each input and seed, r(speech energy, motion speed) of the motion generated
  from the audio, minus the same r for motion generated from the audio with its 1 s chunks
  shuffled (none left in place; a fresh shuffle per seed); the energy is always that of the real
  audio (`metrics.timing_r`: RMS at 30 fps and the 129-value speed, each a 5-frame mean).
- worst snap: the largest one-frame jump over the median jump of its ±15-frame neighbourhood
  (`metrics.snap_ratio`), on every generated sequence, shuffled inputs included.
- prominent beat alignment: `metrics.beat_align_prominent` of the generated motion and of the
  real motion, beside the real motion against chunk-shuffled speech (the control that shows
  the metric measures timing: real motion must score clearly above it).
- the long run: a 60 s (by default) generation through the Rust binary (`s2m generate`, its
  default sampler and windows), whose snaps include every seam.

Inputs: the validation clips (their speech, up to the model's window) and every audio file
given with `--speech` (real speech the model never heard), at the sampler given (default the
CLI's: DDIM-20, guidance 2.5). The validation clips are `evaluate`'s (`--split`, `--split-csv`,
`--eval-on` as there, `run.eval_split`: with `--split beat2-csv` the csv's test takes, and the
real-clip reference is its train takes); the split is `split` in timing.json.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import audio as audio_io
from .. import frame_features as ff
from ..data import windows as win
from ..data.clip import Clip
from ..export import load, weights_digest
from . import metrics as M
from .run import (EvalConfig, EvalSplit, add_eval_split_args, condition_of, eval_split, generate,
                  split_line, split_of_args)


@dataclass
class Input:
    name: str
    audio: np.ndarray  # 16 kHz, exactly `frames` frames' samples
    frames: int
    real: np.ndarray | None  # the real motion of the same speech, when there is one


def read_speech(path: str, max_frames: int) -> Input:
    """Any audio file the Python side reads (WAV, or OGG/FLAC through soundfile/torchaudio),
    mono 16 kHz, cut to the model's window."""
    a, sr = audio_io.read_any(path)
    a = audio_io.resample_to_16k(a, sr)
    n = min(len(a) * 30 // 16000, max_frames)
    return Input(Path(path).name, a[: n * 16000 // 30], n, None)


def inputs_of(clips: list[Clip], speech: list[str], max_frames: int,
              held: list[Clip] | None = None) -> list[Input]:
    """The `held` clips (default: the default split's validation clips of `clips`), then the
    `speech` files."""
    val = win.split(clips)[1] if held is None else held
    out = []
    for c in val:
        n = min(c.frames, max_frames)
        out.append(Input(f"val {c.speaker}/{c.name}", c.audio_span(0, n), n, c.motion[:n]))
    out += [read_speech(p, max_frames) for p in speech]
    return out


def _gen(model, a16: np.ndarray, n: int, ec: EvalConfig, seed: int) -> np.ndarray:
    e, f = condition_of(model, a16, n)
    return generate(model, e, n, ec, seed, f)[0]


def measure(model, inputs: list[Input], ec: EvalConfig, seeds: int, log=print) -> dict:
    rows = {}
    for i, inp in enumerate(inputs):
        gaps, r_gen, r_shuf, snaps, beats = [], [], [], [], []
        for s in range(seeds):
            seed = 100 * i + s + 10_000 * ec.seed
            rng = np.random.default_rng(seed)
            shuffled = M.shuffle_chunks(inp.audio, rng)
            m = _gen(model, inp.audio, inp.frames, ec, seed)
            ms = _gen(model, shuffled, inp.frames, ec, seed)
            r1, r2 = M.timing_r(inp.audio, m), M.timing_r(inp.audio, ms)
            gaps.append(r1 - r2)
            r_gen.append(r1)
            r_shuf.append(r2)
            snaps += [M.snap_ratio(m), M.snap_ratio(ms)]
            beats.append(M.beat_align_prominent(inp.audio, m))
        row = {"timing_gap": float(np.mean(gaps)), "timing_gap_per_seed": gaps,
               "r": float(np.mean(r_gen)), "r_shuffled": float(np.mean(r_shuf)),
               "worst_snap": float(np.max(snaps)), "snaps": snaps,
               "beat_align_prominent": float(np.nanmean(beats))}
        if inp.real is not None:
            row["real"] = real_row(inp.audio, inp.real, np.random.default_rng(7 + i))
        rows[inp.name] = row
        log(f"  {inp.name}: gap {row['timing_gap']:+.3f} (r {row['r']:+.3f} vs shuffled "
            f"{row['r_shuffled']:+.3f}), worst snap {row['worst_snap']:.1f}x, beats "
            f"{row['beat_align_prominent']:.3f}")
    return rows


def real_reference(clips: list[Clip]) -> dict:
    """The real clips against their own speech: timing r, worst snap, prominent beat
    alignment and its chunk-shuffled-speech control (8 shuffles a clip)."""
    out = {}
    for i, c in enumerate(clips):
        if c.seconds < 5:
            continue
        out[f"{c.speaker}/{c.name}"] = real_row(c.audio, c.motion, np.random.default_rng(i))
    return out


def real_row(a16: np.ndarray, motion: np.ndarray, rng: np.random.Generator) -> dict:
    """Real motion against its own speech: timing r, worst snap, prominent beat alignment and
    its control with the speech chunk-shuffled (8 shuffles)."""
    return {
        "r": M.timing_r(a16, motion),
        "worst_snap": M.snap_ratio(motion),
        "beat_align_prominent": M.beat_align_prominent(a16, motion),
        "beat_align_prominent_shuffled_audio": float(np.nanmean(
            [M.beat_align_prominent(M.shuffle_chunks(a16, rng), motion) for _ in range(8)])),
    }


def long_run(model_path: str, speech: list[str], seconds: float, cli: str | None, log=print
             ) -> dict | None:
    """Snaps of one `seconds`-long generation through the Rust binary (its default sampler
    and windowing): the speech files concatenated and repeated to that length."""
    if not speech or seconds <= 0:
        return None
    cli = cli or os.environ.get("S2M_CLI")
    if not cli or not Path(cli).exists():
        log("  long run skipped: no s2m binary (--cli or S2M_CLI)")
        return None
    parts = [audio_io.resample_to_16k(*audio_io.read_any(p)) for p in speech]
    a = np.concatenate(parts)
    reps = int(np.ceil(seconds * 16000 / len(a)))
    a = np.tile(a, reps)[: int(seconds * 16000)]
    with tempfile.TemporaryDirectory() as d:
        wav = Path(d) / "long.wav"
        audio_io.write_wav(str(wav), a, 16000)
        out = Path(d) / "long.npy"
        subprocess.run([cli, "generate", str(wav), "--model", model_path, "-o", str(out),
                        "--quiet"], check=True)
        m = np.load(out)
        m = m[0] if m.ndim == 3 else m
    return {"seconds": seconds, "frames": int(m.shape[0]), "worst_snap": M.snap_ratio(m),
            "timing_r": M.timing_r(a, m)}


def style_transfer(model, pairs: list[tuple[str, np.ndarray, str, np.ndarray]], ec: EvalConfig,
                   seeds: int, log=print) -> dict:
    """`--style`: the speech's frame features (timing) with the reference's prosody vector
    (style). For each (speech, reference) pair: the timing gap of the transfer (the speech
    shuffled, the reference vector kept) and the hand and body speed of the speech alone, the
    reference alone (its own audio, cut to the speech's length) and the transfer."""
    out = {}
    for i, (sname, sa, rname, ra) in enumerate(pairs):
        n = min(len(sa) * 30 // 16000, len(ra) * 30 // 16000, model.cfg.motion.max_frames)
        # The style vector is the whole reference's, as `s2m generate --style` computes it.
        style, _ = ff.encode(model.prosody_encoder, model.gcmvn_mean, model.gcmvn_std, ra)
        sa, ra = sa[: n * 16000 // 30], ra[: n * 16000 // 30]
        es, fs = condition_of(model, sa, n)
        er, fr = condition_of(model, ra, n)
        speeds = {"speech": [], "reference": [], "transfer": []}
        gaps = []
        for s in range(seeds):
            seed = 500 + 100 * i + s
            ms = generate(model, es, n, ec, seed, fs)[0]
            mr = generate(model, er, n, ec, seed, fr)[0]
            mt = generate(model, style, n, ec, seed, fs)[0]
            shuffled = M.shuffle_chunks(sa, np.random.default_rng(seed))
            _, fsh = condition_of(model, shuffled, n)
            mts = generate(model, style, n, ec, seed, fsh)[0]
            gaps.append(M.timing_r(sa, mt) - M.timing_r(sa, mts))
            for k, m in (("speech", ms), ("reference", mr), ("transfer", mt)):
                speeds[k].append(M.part_stats(m))
        row = {"timing_gap": float(np.mean(gaps))}
        for k, st in speeds.items():
            row[k] = {p: float(np.mean([x[p]["speed"] for x in st])) for p in M.PARTS}
        out[f"{sname} + style of {rname}"] = row
        log(f"  style {sname} <- {rname}: gap {row['timing_gap']:+.3f}, hand speed speech "
            f"{row['speech']['hands']:.3f} / reference {row['reference']['hands']:.3f} / "
            f"transfer {row['transfer']['hands']:.3f}")
    return out


def markdown(res: dict) -> str:
    ec = res["config"]
    lines = [f"Sampler {ec['sampler']}-{ec['steps']}, guidance {ec['guidance']}, "
             f"{res['seeds']} seeds per input; model weights sha256 "
             f"`{res['model_weights_sha256'][:16]}`.", ""]
    if res.get("split"):
        lines += [split_line(res["split"]), ""]
    lines += ["| input | timing gap | r / r shuffled | worst snap | prominent beat align | "
              "real r | real snap | real beat align / shuffled speech |",
              "|---|---:|---|---:|---:|---:|---:|---|"]
    for name, r in res["inputs"].items():
        re = r.get("real")
        real = (f"{re['r']:+.3f} | {re['worst_snap']:.1f} | {re['beat_align_prominent']:.3f} / "
                f"{re['beat_align_prominent_shuffled_audio']:.3f}") if re else "- | - | -"
        lines.append(f"| {name} | {r['timing_gap']:+.3f} | {r['r']:+.3f} / "
                     f"{r['r_shuffled']:+.3f} | {r['worst_snap']:.1f} | "
                     f"{r['beat_align_prominent']:.3f} | {real} |")
    s = res["summary"]
    lines += ["", "| summary | value |", "|---|---:|"]
    lines += [f"| {k} | {v:.3f} |" if isinstance(v, float) else f"| {k} | {v} |"
              for k, v in s.items()]
    lines += ["", "Real clips against their own speech:", "",
              "| clip | r | worst snap | prominent beat align / shuffled speech |", "|---|---:|---:|---|"]
    for name, r in res["real"].items():
        lines.append(f"| {name} | {r['r']:+.3f} | {r['worst_snap']:.1f} | "
                     f"{r['beat_align_prominent']:.3f} / {r['beat_align_prominent_shuffled_audio']:.3f} |")
    if res.get("style"):
        lines += ["", "Style transfer (`--style`: the speech's frame features, the reference's "
                  "prosody vector); speed in rad/s:", "",
                  "| speech + style of reference | timing gap | hands: speech / reference / "
                  "transfer | body: speech / reference / transfer |", "|---|---:|---|---|"]
        for name, r in res["style"].items():
            lines.append(f"| {name} | {r['timing_gap']:+.3f} | {r['speech']['hands']:.3f} / "
                         f"{r['reference']['hands']:.3f} / {r['transfer']['hands']:.3f} | "
                         f"{r['speech']['body']:.3f} / {r['reference']['body']:.3f} / "
                         f"{r['transfer']['body']:.3f} |")
    if res.get("long"):
        lo = res["long"]
        lines += ["", f"Long run through the s2m binary: {lo['seconds']:.0f} s ({lo['frames']} "
                  f"frames), worst snap {lo['worst_snap']:.1f}x (seams included), timing r "
                  f"{lo['timing_r']:+.3f}."]
    return "\n".join(lines) + "\n"


def default_style_pairs(speech: list[str]) -> list[tuple[str, np.ndarray, str, np.ndarray]]:
    """Calm espeak-ng speech given the excited rendition's style and the reverse (one voice
    the denoiser never heard), and the first real recording given the excited style."""
    from .run import SENTENCES, VOICES, render_style

    text, voice = " ".join(SENTENCES), VOICES[0]
    calm, excited = render_style("calm", text, voice), render_style("excited", text, voice)
    pairs = [("calm", calm, "excited", excited), ("excited", excited, "calm", calm)]
    if speech:
        a, sr = audio_io.read_any(speech[0])
        pairs.append((Path(speech[0]).name, audio_io.resample_to_16k(a, sr), "excited", excited))
    return pairs


def timing(model_path: str, clips: list[Clip], speech: list[str], ec: EvalConfig, seeds: int,
           out: Path, cli: str | None = None, long_seconds: float = 60.0, log=print,
           style_pairs: list | None = None, split: EvalSplit | None = None) -> dict:
    """`split`: the validation clips and the real reference (`run.eval_split`; None: the
    default split of `clips`)."""
    t0 = time.time()
    sp = split or eval_split(clips)
    model = load(model_path)
    inputs = inputs_of(clips, speech, model.cfg.motion.max_frames, sp.held)
    rows = measure(model, inputs, ec, seeds, log)
    val = [r for k, r in rows.items() if k.startswith("val ")]
    unseen = [r for k, r in rows.items() if not k.startswith("val ")]
    real = real_reference(sp.reference)
    summary = {
        "timing_gap_validation": float(np.mean([r["timing_gap"] for r in val])) if val else float("nan"),
        "timing_gap_validation_min": float(min(r["timing_gap"] for r in val)) if val else float("nan"),
        "timing_gap_speech": float(np.mean([r["timing_gap"] for r in unseen])) if unseen else float("nan"),
        "worst_snap": float(max(r["worst_snap"] for r in rows.values())),
        "beat_align_prominent": float(np.nanmean([r["beat_align_prominent"] for r in rows.values()])),
        "real_r_mean": float(np.mean([r["r"] for r in real.values()])),
        "real_worst_snap": float(max(r["worst_snap"] for r in real.values())),
        "real_beat_align_prominent": float(np.nanmean([r["beat_align_prominent"] for r in real.values()])),
        "real_beat_align_prominent_shuffled_audio": float(np.nanmean(
            [r["beat_align_prominent_shuffled_audio"] for r in real.values()])),
    }
    style = None
    if model.cfg.denoiser.frame_dim and style_pairs:
        style = style_transfer(model, style_pairs, ec, seeds, log)
    res = {"model": model_path, "model_weights_sha256": weights_digest(model_path),
           "style": style,
           "config": ec.__dict__, "split": sp.info, "seeds": seeds, "inputs": rows,
           "summary": summary,
           "real": real, "long": long_run(model_path, speech, long_seconds, cli, log),
           "minutes": round((time.time() - t0) / 60, 1)}
    if res["long"]:
        summary["worst_snap_long"] = res["long"]["worst_snap"]
    out.mkdir(parents=True, exist_ok=True)
    (out / "timing.json").write_text(json.dumps(res, indent=2))
    (out / "timing.md").write_text(markdown(res))
    return res


def add_parser(sub) -> None:
    t = sub.add_parser("timing", help="timing gap, snaps and beat alignment of a model")
    t.add_argument("--model", required=True)
    t.add_argument("--talkshow", action="append", default=[], metavar="DIR")
    t.add_argument("--beat2", action="append", default=[], metavar="DIR")
    add_eval_split_args(t)
    t.add_argument("--speech", action="append", default=[],
                   help="real speech without motion (any length; the first window is used)")
    t.add_argument("--out", required=True)
    t.add_argument("--sampler", default="ddim", choices=["ddim", "ddpm"])
    t.add_argument("--steps", type=int, default=20)
    t.add_argument("--guidance", type=float, default=2.5)
    t.add_argument("--seeds", type=int, default=3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=0)
    t.add_argument("--cli", default=None, help="the s2m binary for the long run (or S2M_CLI)")
    t.add_argument("--long-seconds", type=float, default=60.0)
    t.add_argument("--no-style", action="store_true",
                   help="skip the style-transfer rows (they need espeak-ng)")
    t.set_defaults(fn=_cmd)


def _cmd(a) -> int:
    import torch

    from ..train.run import load_sources

    if a.threads:
        torch.set_num_threads(a.threads)
    if a.seeds < 1:
        raise SystemExit("timing: --seeds must be at least 1")
    ec = EvalConfig(sampler=a.sampler, steps=a.steps, guidance=a.guidance, samples=1, seed=a.seed)
    clips = load_sources(a.talkshow, a.beat2)
    split = split_of_args(a, clips)
    print(split_line(split.info), file=sys.stderr)
    res = timing(a.model, clips, a.speech, ec, a.seeds, Path(a.out), cli=a.cli,
                 long_seconds=a.long_seconds, log=lambda m: print(m, file=sys.stderr),
                 style_pairs=default_style_pairs(a.speech) if not a.no_style else None,
                 split=split)
    print(markdown(res))
    return 0
