#!/usr/bin/env python3
"""s2m's GPU path against PyTorch CUDA eager on the same card: one guided DDPM-1000 sample at the
paper configuration (10 s, 300 frames, batch 1, CFG 2.5), the same random weights, prosody
vector and portable noise, and the agreement of the two motions. Prints a table and writes it
as JSON. The issue's target: s2m's 1000-step sample in <= 0.5x PyTorch CUDA eager's time.

Run by benches/device_gpu.sh on a machine with an NVIDIA GPU (it needs torch with CUDA and the
s2m release binary, which that script carries); it does not run here, where there is no GPU.

    python3 benches/gpu_vs_torch_cuda.py --s2m PATH/TO/s2m [--steps 1000] [--json OUT.json]

PyTorch: `s2m_export.mdm.MDM` (the reference the goldens come from) in float32 eager on cuda,
TF32 off (matmuls in full fp32, as s2m's WGSL kernels compute), cond + uncond batched as one
batch-2 call (as s2m does) and two-pass as the original MDM; times are the loop only, with
torch.cuda.synchronize() before the clock stops. s2m: `s2m generate --device gpu --sampler ddpm
--steps K`, wall of the whole process, and the loop estimated as t(K) - t(10) scaled to K - 10
steps plus 10 steps' share (fixed costs cancel).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "weights-export" / "src"))

sys.path.insert(0, str(ROOT / "benches"))
from compare_pytorch import FRAMES, GUIDANCE, SECONDS, SEED, rel_l2, speech_like, write_wav  # noqa: E402

AGREE_BAR = 1e-3  # rel L2 of the output motion: float32 on two GPUs' reassociation, 1000 steps


def run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--s2m", required=True, type=Path, help="the s2m release binary")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--torch-device", default="cuda", help="cpu: a smoke test of this script without a GPU")
    ap.add_argument("--s2m-device", default="gpu", help="cpu: a smoke test of this script without a GPU")
    args = ap.parse_args()

    import torch
    from s2m_export import diffusion, export, noise
    from s2m_export.mdm import guided

    if args.torch_device == "cuda" and not torch.cuda.is_available():
        print("gpu_vs_torch_cuda: torch sees no CUDA device", file=sys.stderr)
        return 2
    dev = torch.device(args.torch_device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    print(f"# s2m GPU vs PyTorch CUDA eager — {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}")
    card = torch.cuda.get_device_name(0) if dev.type == "cuda" else "none (CPU smoke test)"
    print(f"card: {card}; torch {torch.__version__}")

    work = Path(tempfile.mkdtemp(prefix="s2m-gpu-"))
    model_path = work / "paper.safetensors"
    subprocess.run([sys.executable, "-m", "s2m_export", "export", "--random", "--preset", "paper", "--seed", "0",
                    "--date", "1970-01-01", "-o", str(model_path)], check=True,
                   env={**os.environ, "PYTHONPATH": str(ROOT / "weights-export" / "src")})
    model = export.load(model_path)
    audio = work / "speech10s.wav"
    write_wav(audio, speech_like(SECONDS))
    e_path = work / "prosody.npy"
    subprocess.run([str(args.s2m), "prosody", str(audio), "--model", str(model_path), "-o", str(e_path)], check=True)
    e = torch.from_numpy(np.load(e_path).astype(np.float32)).reshape(1, -1).to(dev)
    k_lo, k = 10, args.steps
    noise_paths = {}
    for kk in (k_lo, k):
        noise_paths[kk] = work / f"noise_k{kk}.npy"
        np.save(noise_paths[kk], noise.sample_noise(SEED, kk, FRAMES))

    den = model.denoiser.to(dev).eval()
    p2 = torch.cat([e, torch.zeros_like(e)])

    def batched(x, t):
        out = den(torch.cat([x, x]), torch.cat([t, t]).to(dev), p2)
        return out[1:] + GUIDANCE * (out[:1] - out[1:])

    def two_pass(x, t):
        return guided(den, x, t.to(dev), e, GUIDANCE)

    dc = model.cfg.diffusion
    spacing = "" if k == dc.steps else str(k)  # section count, as `--sampler ddpm --steps K`
    sched = diffusion.Schedule.make(spacing, steps=dc.steps, s=dc.cosine_s, max_beta=dc.max_beta)
    nz = torch.from_numpy(noise.sample_noise(SEED, k, FRAMES)).to(dev)
    std, mean = model.motion_std.to(dev), model.motion_mean.to(dev)

    rows, torch_x = [], {}
    where = "CUDA" if dev.type == "cuda" else dev.type.upper()
    names = (f"PyTorch {where} eager, batched CFG", f"PyTorch {where} eager, two-pass CFG")
    for name, fn in zip(names, (batched, two_pass)):
        best = float("inf")
        for _ in range(args.repeats):
            sync()
            t0 = time.perf_counter()
            with torch.no_grad():
                x0 = diffusion.sample(fn, sched, nz, sampler="ddpm")
            sync()
            best = min(best, time.perf_counter() - t0)
        torch_x[name] = (x0 * std + mean).cpu().numpy()
        rows.append({"implementation": name, "sample_s": best, "ms_per_step": 1e3 * best / k})
        print(f"{name}: {best:.2f} s ({1e3 * best / k:.2f} ms/step)")

    out = {kk: work / f"s2m_k{kk}.npy" for kk in (k_lo, k)}
    walls = {}
    for kk in (k_lo, k):
        cmd = [str(args.s2m), "generate", str(audio), "--model", str(model_path), "-o", str(out[kk]), "--device",
               args.s2m_device, "--sampler", "ddpm", "--steps", str(kk), "--noise", str(noise_paths[kk]), "--prosody",
               str(e_path), "--quiet"]
        walls[kk] = min(run(cmd) for _ in range(args.repeats))
    per_step = (walls[k] - walls[k_lo]) / (k - k_lo)
    loop = per_step * k
    s2m_x = np.load(out[k])
    rows.append({"implementation": f"s2m CLI, {args.s2m_device.upper()}" + (" (wgpu)" if args.s2m_device == "gpu" else ""), "sample_s": loop, "ms_per_step": 1e3 * per_step,
                 "process_wall_s": walls[k]})
    base = rows[0]["sample_s"]
    print()
    print(f"| implementation | {k}-step guided sample, s | ms / guided step | time vs PyTorch batched |")
    print("|---|---:|---:|---:|")
    for r in rows:
        print(f"| {r['implementation']} | {r['sample_s']:.2f} | {r['ms_per_step']:.2f} | {r['sample_s'] / base:.2f}× |")
    print(f"(s2m's loop = (t({k}) - t({k_lo})) / {k - k_lo} × {k}; whole process {walls[k]:.2f} s)")
    agree = rel_l2(s2m_x, torch_x[names[0]])
    print(f"agreement: rel L2 of s2m vs PyTorch batched motion {agree:.2e} (bar {AGREE_BAR:g})")
    ratio = loop / base
    print(f"target (s2m <= 0.5x PyTorch batched): {'met' if ratio <= 0.5 else 'NOT met'} ({ratio:.2f}x)")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "rel_l2": agree, "ratio": ratio}, indent=1))
    return 0 if agree <= AGREE_BAR else 1


if __name__ == "__main__":
    sys.exit(main())
