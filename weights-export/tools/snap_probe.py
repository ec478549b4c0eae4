"""Where a model's worst snaps sit (weights-export/RESULTS.md "Snaps: where they come from").

    .venv/bin/python weights-export/tools/snap_probe.py MODEL

Samples the validation clips and two real recordings with DDIM-10/20/50 (seeds 0, 1) and prints
each run's worst snap as `ratio x @ frame / joint (jump rad)`; then, for the second validation
clip, the worst snap's frame at other window lengths, in the null condition, and with the frames'
pe rows shifted by an offset (frame n reads pe[1 + o + n]); and the worst snap of the model's x0
estimate after each DDIM-20 step (noisiest first), to see when in sampling the jump forms."""

from __future__ import annotations

import sys

import numpy as np
import torch

from s2m_export.diffusion import Schedule, sample
from s2m_export.evaluate import timing as T
from s2m_export.evaluate.run import EvalConfig, condition_of, generate
from s2m_export.export import load
from s2m_export.mdm import guided
from s2m_export.train.run import load_sources

SPEECH = "../shared/data/speech/"


def worst(m: np.ndarray) -> tuple[float, int, int, float]:
    d = np.linalg.norm(np.diff(m, axis=0), axis=1)
    r = [d[n] / np.median(d[max(0, n - 15):n + 16]) for n in range(len(d))]
    n = int(np.argmax(r))
    jd = np.linalg.norm((m[n + 1] - m[n]).reshape(43, 3), axis=1)
    return float(r[n]), n, int(jd.argmax()), float(jd.max())


def fmt(w) -> str:
    return f"{w[0]:.0f}x@{w[1]}/j{w[2]}({w[3]:.2f})"


def main(path: str) -> None:
    torch.set_num_threads(1)
    model = load(path)
    clips = load_sources(["../shared/data/talkshow-clips"], [])
    inputs = T.inputs_of(clips, [SPEECH + "librispeech_3436-172162-0000.hq.ogg",
                                 SPEECH + "talkshow_demo_1st-page.wav"], 300)
    for steps in (10, 20, 50):
        ec = EvalConfig(sampler="ddim", steps=steps, guidance=2.5, samples=1)
        runs = []
        for inp in inputs:
            e, f = condition_of(model, inp.audio, inp.frames)
            runs += [fmt(worst(generate(model, e, inp.frames, ec, s, f)[0])) for s in range(2)]
        print(f"DDIM-{steps}:", " ".join(runs))
    inp = inputs[1]
    ec = EvalConfig(sampler="ddim", steps=20, guidance=2.5, samples=1)
    for n in (300, 260, 240):
        e, f = condition_of(model, inp.audio, n)
        print(f"{inp.name}, {n} frames:", fmt(worst(generate(model, e, n, ec, 0, f)[0])))
    print(f"{inp.name}, null condition:", fmt(worst(generate(model, None, 300, ec, 0)[0])))
    den, dc = model.denoiser, model.cfg.diffusion
    sched = Schedule.make("ddim20", steps=dc.steps, s=dc.cosine_s, max_beta=dc.max_beta)
    n = 240
    e, f = condition_of(model, inp.audio, n)
    kw = {} if f is None else {"frames": torch.from_numpy(f).unsqueeze(0)}
    for off in (0, 10, 30, 60):
        noise = torch.randn((1, sched.num_steps + 1, n, 129), generator=torch.Generator().manual_seed(0))
        po = torch.tensor([off])

        def fn(x, t):
            c = den(x, t, e[None], pos_offset=po, **kw)
            u = den(x, t, e[None], uncond=True, pos_offset=po, **kw)
            return u + 2.5 * (c - u)

        m = (sample(fn, sched, noise, sampler="ddim")[0] * model.motion_std + model.motion_mean).numpy()
        w = worst(m)
        print(f"{inp.name}, pe offset {off}: {fmt(w)} (frame + offset = {w[1] + off})")
    e, f = condition_of(model, inp.audio, inp.frames)
    fr = None if f is None else torch.from_numpy(f)[None]
    for seed in (0, 1):
        noise = torch.randn((1, sched.num_steps + 1, inp.frames, 129),
                            generator=torch.Generator().manual_seed(seed))
        trace: list = []
        sample(lambda x, t: guided(den, x, t, e[None], 2.5, frames=fr), sched, noise,
               sampler="ddim", trace=trace)
        per_step = [worst((h[0] * model.motion_std + model.motion_mean).numpy())[0] for h in trace]
        print(f"{inp.name}, seed {seed}, x0 estimate's worst snap per step:",
              " ".join(f"{r:.0f}" for r in per_step))


if __name__ == "__main__":
    main(sys.argv[1])
