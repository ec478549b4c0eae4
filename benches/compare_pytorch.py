#!/usr/bin/env python3
"""s2m against the PyTorch reference, side by side, in one run (BENCHMARKS.md shows its output).

    .venv/bin/python benches/compare_pytorch.py [--threads 2,1] [--repeats 3] [--json OUT]

Run from the repository after the README's set-up (`scripts/test.sh` makes `.venv`;
`cargo build --release -p s2m-cli` makes `target/release/s2m`); it says what is missing and
exits 2 without them.

What it does, on ONE random paper-size model file (`python -m s2m_export export --random
--preset paper --seed 0`), ONE 10 s input (300 frames, one window) and the same noise and
prosody vector everywhere:

- PyTorch reference (`s2m_export.mdm.MDM` + `s2m_export.diffusion.sample`, DDIM η 0, CFG 2.5),
  in this process, two ways: **two-pass** CFG (`s2m_export.mdm.guided`: cond and uncond as two
  batch-1 calls, as the original MDM's ClassifierFreeSampleModel and `make_fixtures.py` /
  `evaluate` do) and **batched** (cond + uncond as one batch-2 call, as s2m does).
- s2m through the release CLI: `s2m generate --device cpu --sampler ddim --steps K --noise
  NOISE.npy --prosody E.npy` (the same noise and prosody pinned), wall time of the process;
  and `--device gpu` when a hardware adapter exists (found with `--device auto -v`).

Per guided step = (t(K=12) − t(K=2)) / 10, best of `--repeats` for each K, so model load,
file I/O and process start cancel; per forward (one sequence's denoiser pass) = half a guided
step, for two-pass and batched alike. DDIM-50 is measured (CLI: whole-process wall time;
PyTorch: the sampling loop). DDPM-1000 is EXTRAPOLATED: fixed cost + 1000 × per-step time
(a DDPM step costs what a DDIM step does: the same forward, a different update). Real-time factor
= 10 s of audio / DDIM-50 seconds. GFLOP/s counts one guided step's matmul FLOPs from the
config (2·M·N·K per product, attention's QKᵀ and PV included, element-wise ops not) over its
time; the GEMM probe is `torch.matmul` of [600,512]×[512,1536] f32 at the same thread count (run
before and after the timings; the faster counts).

Threads: PyTorch `torch.set_num_threads(n)`; s2m reads its matmul thread-count variable(s),
named in ARCHITECTURE.md (every `*_THREADS` name there is set to n, with MATMUL_NUM_THREADS and
RAYON_NUM_THREADS as a fallback). CPU time / wall time of each run is printed as a check: about n
for n threads on an idle machine, less when other work shares it.

Agreement: rel L2 ‖a − b‖₂ / ‖b‖₂ of the output motion (radians, after de-normalisation) of the
CLI vs PyTorch batched for the same noise and prosody, bar 1e-4 (SPEC §9); a run over the bar
exits 1 after printing everything. Peak resident memory (`/usr/bin/time -v` "Maximum resident
set size", else the kernel's ru_maxrss of the child: the same number) of `s2m generate` on 10 s
and on 10 min of audio (windowed), paper model, DDIM-2, CPU.

ECAPA encoder vs PyTorch (`--ecapa-only` runs just this; `--no-ecapa` skips it): the prosody
encoder alone (SeamlessExpressive's ECAPA-TDNN at its base size, the model file's
`prosody_encoder.*`) on the fbank of the same 10 s clip (998 frames). s2m: the example
`crates/s2m-core/examples/ecapa_timing.rs` (`cargo build --release -p s2m-core --example
ecapa_timing`) loads the model file, computes fbank + gcmvn, writes that input as .npy, and
times `EcapaTdnn::forward_with` (fast path, in an n-thread rayon pool) and `forward_reference`
(the ndarray path it replaced, with MATMUL_NUM_THREADS = n), best of `--ecapa-reps`. PyTorch:
`s2m_export.ecapa_tdnn.ECAPA_TDNN` with the same weights (`export.load`), on that same input,
`torch.set_num_threads(n)`, `torch.inference_mode()`, 2 warm-up calls, best of `--ecapa-reps`.
The two alternate `--repeats` times per thread count (best over all). Agreement: rel L2 of the
prosody vectors vs PyTorch, bar 1e-4.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
import wave
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / ".venv"
VENV_PY = VENV / "bin" / "python"
CLI = ROOT / "target" / "release" / "s2m"
ECAPA_BIN = ROOT / "target" / "release" / "examples" / "ecapa_timing"
ECAPA_BAR = 1e-4  # prosody vector vs PyTorch, rel L2

FRAMES = 300  # 10 s at 30 fps: one window of the paper config
SECONDS = 10.0
RATE = 16_000
SEED = 0
GUIDANCE = 2.5
K_LO, K_HI, K_SAMPLE = 2, 12, 50
BAR = 1e-4  # SPEC §9: a full sample vs the reference, rel L2
GPU_BAR = 1e-3  # SPEC §9's GPU per-sample bar, NMSE 1e-6 = rel L2 1e-3
GEMM = (600, 512, 1536)
FALLBACK_THREAD_VARS = ("MATMUL_NUM_THREADS", "RAYON_NUM_THREADS")


# ---------------------------------------------------------------------------------------------
# set-up checks


def preflight(need_cli: bool = True, need_ecapa: bool = True) -> None:
    """Re-run under the repository's venv; say what is missing and exit 2 without it."""
    missing = []
    if not VENV_PY.exists():
        missing.append(f"{VENV_PY} (the venv: run scripts/test.sh, README 'Test')")
    elif Path(sys.prefix).resolve() != VENV.resolve() and not os.environ.get("S2M_COMPARE_REEXEC"):
        os.environ["S2M_COMPARE_REEXEC"] = "1"  # once: a broken venv must not loop
        os.execv(str(VENV_PY), [str(VENV_PY), str(Path(__file__).resolve()), *sys.argv[1:]])
    else:
        for mod in ("torch", "numpy", "s2m_export"):
            try:
                __import__(mod)
            except ImportError as e:
                missing.append(f"python module {mod} in {VENV} ({e}; `.venv/bin/pip install -e weights-export`)")
    if need_cli and not CLI.exists():
        missing.append(f"{CLI} (the release binary: cargo build --release -p s2m-cli)")
    if need_ecapa and not ECAPA_BIN.exists():
        missing.append(f"{ECAPA_BIN} (cargo build --release -p s2m-core --example ecapa_timing)")
    if missing:
        print("compare_pytorch.py: missing:", file=sys.stderr)
        for m in missing:
            print(f"  - {m}", file=sys.stderr)
        sys.exit(2)


def thread_vars() -> list[str]:
    """The thread-count variables ARCHITECTURE.md names (plus the fallbacks)."""
    text = (ROOT / "ARCHITECTURE.md").read_text(encoding="utf-8")
    found = sorted(set(re.findall(r"\b([A-Z][A-Z0-9_]*_THREADS)\b", text)))
    return found + [v for v in FALLBACK_THREAD_VARS if v not in found]


# ---------------------------------------------------------------------------------------------
# machine and repository state


def sh(*cmd: str) -> str:
    try:
        return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        return ""


def mtime(path: Path) -> str:
    if not path.exists():
        return "missing"
    return datetime.datetime.fromtimestamp(path.stat().st_mtime).strftime("%Y-%m-%d %H:%M:%S")


def machine() -> dict:
    lscpu = sh("lscpu")
    field = lambda k: next((l.split(":", 1)[1].strip() for l in lscpu.splitlines() if l.startswith(k + ":")), "?")
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu": field("Model name"),
        "cpus": field("CPU(s)"),
        "cores_per_socket": field("Core(s) per socket"),
        "sockets": field("Socket(s)"),
        "host": platform.node(),
        "kernel": platform.release(),
        "load_avg_start": os.getloadavg(),
        "git_head": sh("git", "rev-parse", "--short", "HEAD"),
        "git_diff_shortstat": sh("git", "diff", "--shortstat") or "clean",
        "git_diff_files": sh("git", "diff", "--name-only").split(),
        "binary_mtime": mtime(CLI),
        "ecapa_binary_mtime": mtime(ECAPA_BIN),
    }


# ---------------------------------------------------------------------------------------------
# inputs


def speech_like(seconds: float, seed: int = 1):
    """A gliding tone with a 4 Hz syllable envelope plus a little noise (benches/cpu.rs)."""
    import numpy as np

    n = int(round(seconds * RATE))
    t = np.arange(n, dtype=np.float64) / RATE
    f0 = 120.0 + 40.0 * np.sin(0.5 * t)
    phase = 2 * np.pi * np.cumsum(f0) / RATE
    env = 0.5 + 0.5 * np.sin(2 * np.pi * 4.0 * t)
    x = 0.3 * env * np.sin(phase) + 0.01 * np.random.default_rng(seed).standard_normal(n)
    return np.clip(x, -1, 1)


def write_wav(path: Path, x) -> None:
    import numpy as np

    pcm = (np.asarray(x) * 32767).astype("<i2").tobytes()
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(RATE)
        w.writeframes(pcm)


# ---------------------------------------------------------------------------------------------
# running the CLI


def run_cli(args: list[str], env: dict[str, str] | None = None, time_v: bool = False) -> dict:
    """Run `s2m ARGS` (under `/usr/bin/time -v` with `time_v`): wall seconds, CPU seconds of
    the child (user + sys, from wait4), peak RSS in KiB (time's "Maximum resident set size",
    else the child's ru_maxrss: the same kernel number) and stderr."""
    cmd = [str(CLI), *args]
    if time_v:
        cmd = ["/usr/bin/time", "-v", *cmd]
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = p.stderr.read() if p.stderr else b""
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    err_s = err.decode(errors="replace")
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}):\n{err_s}")
    maxrss = ru.ru_maxrss
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", err_s)
    if time_v and m:
        maxrss = int(m.group(1))
    return {"wall": wall, "cpu": ru.ru_utime + ru.ru_stime, "maxrss_kib": maxrss, "stderr": err_s}


def gen_args(model: Path, audio: Path, out: Path, k: int, device: str, noise: Path | None,
             prosody: Path | None) -> list[str]:
    a = ["generate", str(audio), "--model", str(model), "-o", str(out), "--device", device,
         "--sampler", "ddim", "--steps", str(k), "--guidance", str(GUIDANCE), "--quiet"]
    if noise is not None:
        a += ["--noise", str(noise)]
    if prosody is not None:
        a += ["--prosody", str(prosody)]
    return a


# ---------------------------------------------------------------------------------------------
# FLOPs


def forward_flops(cfg, n: int) -> float:
    """Matmul FLOPs of one denoiser forward of ONE sequence (n frames + the condition token):
    2·M·N·K per product; attention's QKᵀ and PV are 2·L²·d each over all heads."""
    d, ff, layers, e, f = cfg.latent_dim, cfg.ff_size, cfg.num_layers, cfg.prosody_dim, cfg.motion_dim
    tok = n + 1
    flops = 2 * n * f * d  # input_process
    flops += 2 * 2 * d * d  # embed_timestep: two d×d Linears on one row
    flops += 2 * e * d  # embed_prosody
    per_layer = (
        2 * tok * d * 3 * d  # in_proj (q, k, v)
        + 2 * 2 * tok * tok * d  # QKᵀ and PV
        + 2 * tok * d * d  # out_proj
        + 2 * 2 * tok * d * ff  # linear1, linear2
    )
    flops += layers * per_layer
    flops += 2 * n * d * f  # output_process
    return float(flops)


# ---------------------------------------------------------------------------------------------
# PyTorch


def torch_sampler(model, e, mode: str):
    """The guided denoiser call `sample` runs: two-pass (`mdm.guided`) or cond+uncond batched."""
    import torch
    from s2m_export.mdm import guided

    den = model.denoiser
    p = e.reshape(1, -1)
    if mode == "two-pass":
        return lambda x, t: guided(den, x, t, p, GUIDANCE)
    p2 = torch.cat([p, torch.zeros_like(p)])
    s = torch.tensor(GUIDANCE, dtype=torch.float32)

    def batched(x, t):
        out = den(torch.cat([x, x]), torch.cat([t, t]), p2)
        c, u = out[:1], out[1:]
        return u + s * (c - u)

    return batched


def torch_run(model, e, mode: str, k: int):
    """One DDIM-k sample on the portable noise of SEED: (wall seconds of the loop, CPU seconds
    of this process meanwhile, motion [N, 129])."""
    import torch
    from s2m_export import diffusion, noise

    dc = model.cfg.diffusion
    sched = diffusion.Schedule.make(f"ddim{k}", steps=dc.steps, s=dc.cosine_s, max_beta=dc.max_beta)
    nz = torch.from_numpy(noise.sample_noise(SEED, k, FRAMES))
    fn = torch_sampler(model, e, mode)
    t0, c0 = time.perf_counter(), time.process_time()
    with torch.no_grad():
        x0 = diffusion.sample(fn, sched, nz, sampler="ddim", eta=0.0)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    return dt, cpu, (x0 * model.motion_std + model.motion_mean).numpy()


def gemm_probe() -> float:
    """torch.matmul [600,512]x[512,1536] f32 GFLOP/s (best of 3 runs of >= 0.3 s each)."""
    import torch

    m, k, n = GEMM
    g = torch.Generator().manual_seed(0)
    a = torch.randn(m, k, generator=g)
    b = torch.randn(k, n, generator=g)
    for _ in range(5):
        torch.matmul(a, b)
    best = float("inf")
    for _ in range(3):
        reps, t0 = 0, time.perf_counter()
        while True:
            torch.matmul(a, b)
            reps += 1
            dt = time.perf_counter() - t0
            if dt >= 0.3:
                break
        best = min(best, dt / reps)
    return 2.0 * m * k * n / best / 1e9


# ---------------------------------------------------------------------------------------------


def rel_l2(a, b) -> float:
    import numpy as np

    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def summarise(times: dict[int, float]) -> dict:
    """Per-step and fixed cost from best times at K_LO, K_HI; DDIM-50 as measured; DDPM-1000
    extrapolated."""
    step = (times[K_HI] - times[K_LO]) / (K_HI - K_LO)
    fixed = times[K_LO] - K_LO * step
    return {
        "step_s": step,
        "forward_s": step / 2,
        "fixed_s": fixed,
        "ddim50_s": times.get(K_SAMPLE),
        "ddpm1000_s_extrapolated": fixed + 1000 * step,
        "times": times,
    }


# ---------------------------------------------------------------------------------------------
# ECAPA encoder alone


def ecapa_s2m(model_path: Path, audio: Path, out: Path, n: int, reps: int, reference: bool) -> dict:
    """One run of the `ecapa_timing` example at n threads: {path: {best_ms, median_ms, cpu_best_ms}}."""
    env = dict(os.environ, RAYON_NUM_THREADS=str(n), MATMUL_NUM_THREADS=str(n))
    if not reference:
        env["S2M_SKIP_REFERENCE"] = "1"
    p = subprocess.run([str(ECAPA_BIN), str(model_path), str(audio), str(out), str(reps), str(n)],
                       cwd=ROOT, env=env, capture_output=True, text=True, check=False)
    if p.returncode != 0:
        raise RuntimeError(f"ecapa_timing failed ({p.returncode}):\n{p.stderr}")
    rows = {}
    for line in p.stdout.splitlines():
        kv = dict(f.split("=", 1) for f in line.split()[1:] if "=" in f)
        if "path" in kv:
            rows[kv["path"]] = {k: float(kv[k]) for k in ("best_ms", "median_ms", "cpu_best_ms")}
    return rows


def ecapa_torch(enc, x, n: int, reps: int) -> tuple[float, float, float, object]:
    """PyTorch ECAPA_TDNN forward at n threads: best ms, median ms, best CPU ms, the vector."""
    import torch

    torch.set_num_threads(n)
    ts, cpu = [], []
    with torch.inference_mode():
        for _ in range(2):
            e = enc(x)
        for _ in range(reps):
            t0, c0 = time.perf_counter(), time.process_time()
            e = enc(x)
            ts.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.process_time() - c0) * 1e3)
    ts.sort()
    return ts[0], ts[len(ts) // 2], min(cpu), e[0].numpy()


def ecapa_compare(model, model_path: Path, audio: Path, work: Path, threads: list[int], repeats: int,
                  reps: int) -> tuple[list[dict], list[dict], bool]:
    """The ECAPA table: per thread count, PyTorch eager vs s2m fast vs s2m reference (the
    path before the fast one), implementations alternating `repeats` times."""
    import numpy as np
    import torch

    out = work / "ecapa"
    out.mkdir(exist_ok=True)
    ecapa_s2m(model_path, audio, out, 1, 1, reference=False)  # writes the input; warms the page cache
    x_np = np.load(out / "fbank_normed.npy")
    x = torch.from_numpy(x_np).unsqueeze(0)
    enc = model.prosody_encoder.eval()
    print(f"ECAPA encoder: {x_np.shape[0]} fbank frames; best of {reps} forwards, {repeats} alternating "
          f"rounds (PyTorch, then s2m) per thread count", flush=True)
    rows, vectors = [], {}
    for n in threads:
        best = {k: [float("inf")] * 3 for k in ("torch", "fast", "fast-fresh-workspace", "reference")}
        load = []
        for r in range(repeats):
            load.append(os.getloadavg()[0])
            tb, tm, tc, e = ecapa_torch(enc, x, n, reps)
            vectors[f"torch_t{n}"] = e
            best["torch"] = [min(a, b) for a, b in zip(best["torch"], (tb, tm, tc))]
            # the reference path is slow and only the "before" column: its first round only
            s = ecapa_s2m(model_path, audio, out, n, reps, reference=(r == 0))
            for path in ("fast", "fast-fresh-workspace", "reference"):
                if path in s:
                    v = s[path]
                    best[path] = [min(a, b) for a, b in zip(best[path], (v["best_ms"], v["median_ms"], v["cpu_best_ms"]))]
            vectors[f"fast_t{n}"] = np.load(out / "prosody_fast.npy")
            if r == 0:
                vectors[f"reference_t{n}"] = np.load(out / "prosody_reference.npy")
        load.append(os.getloadavg()[0])
        row = {"threads": n, "torch_ms": best["torch"][0], "torch_median_ms": best["torch"][1],
               "torch_cpu_ms": best["torch"][2], "fast_ms": best["fast"][0], "fast_median_ms": best["fast"][1],
               "fast_cpu_ms": best["fast"][2], "fresh_ms": best["fast-fresh-workspace"][0],
               "fresh_ratio": best["fast-fresh-workspace"][0] / best["torch"][0],
               "reference_ms": best["reference"][0],
               "reference_cpu_ms": best["reference"][2], "load_min": min(load), "load_max": max(load)}
        row["fast_ratio"] = row["fast_ms"] / row["torch_ms"]
        row["reference_ratio"] = row["reference_ms"] / row["torch_ms"]
        rows.append(row)
        print(f"  {n} thread(s): PyTorch {row['torch_ms']:.1f} ms, s2m {row['fast_ms']:.1f} ms "
              f"({row['fast_ratio']:.2f}×), s2m reference path {row['reference_ms']:.1f} ms", flush=True)
    print()
    print("| threads | PyTorch eager ms | s2m ms (`forward_with`) | s2m / PyTorch | s2m `forward` ms (fresh workspace) "
          "| that / PyTorch | s2m reference path ms (before) | reference / PyTorch | CPU-ms PyTorch / s2m | load average |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        print(f"| {r['threads']} | {r['torch_ms']:.1f} | **{r['fast_ms']:.1f}** | **{r['fast_ratio']:.2f}×** | "
              f"{r['fresh_ms']:.1f} | {r['fresh_ratio']:.2f}× | "
              f"{r['reference_ms']:.1f} | {r['reference_ratio']:.2f}× | {r['torch_cpu_ms']:.0f} / {r['fast_cpu_ms']:.0f} | "
              f"{r['load_min']:.1f}–{r['load_max']:.1f} |")
    print("ms: best forward (median in the JSON). `forward_with` keeps one workspace between calls; "
          "`forward` (what `Model::prosody` calls) allocates it per call. CPU-ms: best CPU time of one "
          "forward (all threads; `forward_with` for s2m).")
    checks, failed = [], False
    n0 = threads[0]
    pairs = [(f"s2m fast ({n} thr.) vs PyTorch ({n} thr.)", f"fast_t{n}", f"torch_t{n}", ECAPA_BAR) for n in threads]
    pairs.append((f"s2m reference path vs PyTorch ({n0} thr.)", f"reference_t{n0}", f"torch_t{n0}", ECAPA_BAR))
    pairs += [(f"s2m fast {n} thr. vs {n0} thr.", f"fast_t{n}", f"fast_t{n0}", None) for n in threads[1:]]
    print(f"agreement of the prosody vector (rel L2; bar {ECAPA_BAR:g}):")
    for name, a, b, bar in pairs:
        r = rel_l2(vectors[a], vectors[b])
        bad = bar is not None and not r <= bar
        failed |= bad
        print(f"  {name}: {r:.2e}{'  OVER THE BAR' if bad else ''}")
        checks.append({"name": name, "rel_l2": r, "bar": bar})
    return rows, checks, failed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", default="2,1", help="thread counts to run, comma-separated (default 2,1)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of K=2 and K=12 each; the best counts")
    ap.add_argument("--no-memory", action="store_true", help="skip the 10 s / 10 min peak-memory runs")
    ap.add_argument("--json", type=Path, help="also write every number to this file")
    ap.add_argument("--keep", type=Path, help="work in this folder (kept) instead of a temporary one")
    ap.add_argument("--preset", choices=("paper", "demo"), default="paper",
                    help="model size (default paper; demo is a quick check of the script)")
    ap.add_argument("--gpu-software", action="store_true",
                    help="take the GPU rows on a software adapter too (checks the GPU path, times nothing useful)")
    ap.add_argument("--ecapa-only", action="store_true", help="only the ECAPA encoder comparison")
    ap.add_argument("--no-ecapa", action="store_true", help="skip the ECAPA encoder comparison")
    ap.add_argument("--ecapa-reps", type=int, default=7, help="ECAPA forwards per round; the best counts")
    args = ap.parse_args()
    preflight(need_cli=not args.ecapa_only, need_ecapa=not args.no_ecapa)

    import numpy as np
    import torch
    from s2m_export import export, noise

    threads = [int(t) for t in args.threads.split(",")]
    tvars = thread_vars()
    info = machine()
    print(f"# s2m vs PyTorch — {info['date']}")
    print(f"machine: {info['cpu']}, {info['cpus']} CPUs ({info['sockets']} socket × {info['cores_per_socket']} cores), "
          f"kernel {info['kernel']}, load average at start {info['load_avg_start'][0]:.2f}")
    print(f"repository: HEAD {info['git_head']}, uncommitted: {info['git_diff_shortstat']}; "
          f"target/release/s2m built {info['binary_mtime']}, ecapa_timing built {info['ecapa_binary_mtime']}")
    print(f"torch {torch.__version__}; s2m thread variables set: {', '.join(tvars)}")
    print()

    work = args.keep or Path(tempfile.mkdtemp(prefix="s2m-compare-"))
    work.mkdir(parents=True, exist_ok=True)
    results: dict = {"machine": info, "thread_vars": tvars, "rows": [], "checks": [], "memory": {}}
    try:
        # --- the model, the input, the prosody vector, the noise -----------------------------
        model_path = work / f"{args.preset}.safetensors"
        if not model_path.exists():
            subprocess.run([sys.executable, "-m", "s2m_export", "export", "--random", "--preset", args.preset,
                            "--seed", "0", "--date", "1970-01-01", "-o", str(model_path)], cwd=ROOT, check=True)
        model = export.load(model_path)
        cfg = model.cfg.denoiser
        audio = work / "speech10s.wav"
        write_wav(audio, speech_like(SECONDS))
        failed = False
        if not args.no_ecapa:
            rows_e, checks_e, bad = ecapa_compare(model, model_path, audio, work, threads, args.repeats,
                                                  args.ecapa_reps)
            results["ecapa"] = {"rows": rows_e, "checks": checks_e}
            failed |= bad
            print()
        if args.ecapa_only:
            info["load_avg_end"] = os.getloadavg()
            print(f"load average at the end {info['load_avg_end'][0]:.2f}")
            if args.json:
                args.json.write_text(json.dumps(results, indent=2, default=str))
            return 1 if failed else 0
        e_path = work / "prosody.npy"
        run_cli(["prosody", str(audio), "--model", str(model_path), "-o", str(e_path)])
        e_np = np.load(e_path).astype(np.float32)
        e = torch.from_numpy(e_np)
        noise_paths = {}
        for k in (1, K_LO, K_HI, K_SAMPLE):
            noise_paths[k] = work / f"noise_k{k}.npy"
            np.save(noise_paths[k], noise.sample_noise(SEED, k, FRAMES))
        fwd = forward_flops(cfg, FRAMES)
        step_flops = 2 * fwd
        print(f"model: {args.preset} preset, random weights seed 0 (d {cfg.latent_dim}, {cfg.num_heads} heads, "
              f"{cfg.num_layers} layers, ff {cfg.ff_size}); input: {SECONDS:.0f} s, {FRAMES} frames, batch 1, "
              f"DDIM η 0, CFG {GUIDANCE}; one forward (1 sequence) = {fwd / 1e9:.2f} GFLOP, "
              f"a guided step = {step_flops / 1e9:.2f} GFLOP")
        print()

        def cli_env(n: int) -> dict[str, str]:
            env = dict(os.environ)
            for v in tvars:
                env[v] = str(n)
            return env

        def one_run(impl: str, n: int, k: int) -> tuple[float, np.ndarray, float | None]:
            """One DDIM-k sample: (wall seconds, motion, CPU seconds)."""
            if impl in ("two-pass", "batched"):
                torch.set_num_threads(n)
                dt, cpu, x = torch_run(model, e, impl, k)
                return dt, x, cpu
            out = work / f"{impl}_t{n}_k{k}.npy"
            r = run_cli(gen_args(model_path, audio, out, k, impl, noise_paths[k], e_path), cli_env(n))
            return r["wall"], np.load(out), r["cpu"]

        # --- GPU: is there a hardware adapter? (`--device auto` only takes a hardware one) ----
        probe = run_cli(["-v", *gen_args(model_path, audio, work / "probe.npy", 1,
                                         "gpu" if args.gpu_software else "auto", noise_paths[1], e_path)])
        m = re.search(r"sampling on (GPU [^\n]*)", probe["stderr"])
        gpu = m.group(1).strip() if m else None
        print(f"GPU: {gpu or 'no hardware adapter (--device auto chose the CPU); GPU rows not measured'}")
        print()

        # --- timings: implementations interleaved, so a change in the machine's load hits all --
        names = {"two-pass": "PyTorch two-pass CFG", "batched": "PyTorch batched CFG", "cpu": "s2m CLI, CPU"}
        rows = []
        outputs: dict[str, np.ndarray] = {}
        for n in threads:
            torch.set_num_threads(n)
            probe_gf = gemm_probe()
            print(f"[{n} thread(s)] GEMM probe torch.matmul {GEMM[0]}x{GEMM[1]} @ {GEMM[1]}x{GEMM[2]}: "
                  f"{probe_gf:.1f} GFLOP/s", flush=True)
            impls = ["two-pass", "batched", "cpu"] + (["gpu"] if gpu and n == threads[0] else [])
            best = {(i, k): float("inf") for i in impls for k in (K_LO, K_HI)}
            best_cpu = dict(best)
            cpu_ratio: dict[str, float | None] = {}
            for i in impls:
                one_run(i, n, 1)  # warm-up: page cache, allocator, thread pool
            for _ in range(args.repeats):
                for i in impls:
                    for k in (K_LO, K_HI):
                        dt, x, cpu = one_run(i, n, k)
                        if dt < best[i, k]:
                            best[i, k] = dt
                            if k == K_HI:
                                cpu_ratio[i] = cpu / dt
                        best_cpu[i, k] = min(best_cpu[i, k], cpu)
                        outputs[f"{i}_t{n}_k{k}"] = x
            probe_after = gemm_probe()  # again after the timings: the better of the two counts
            if probe_after > probe_gf:
                print(f"  GEMM probe after the timings: {probe_after:.1f} GFLOP/s (used)", flush=True)
                probe_gf = probe_after
            for i in impls:
                dt, x, _ = one_run(i, n, K_SAMPLE)
                outputs[f"{i}_t{n}_k{K_SAMPLE}"] = x
                s = summarise({K_LO: best[i, K_LO], K_HI: best[i, K_HI], K_SAMPLE: dt})
                s["cpu_step_s"] = (best_cpu[i, K_HI] - best_cpu[i, K_LO]) / (K_HI - K_LO)
                s.update(impl=names.get(i, f"s2m CLI, {gpu}"), threads=None if i == "gpu" else n,
                         probe_gflops=None if i == "gpu" else probe_gf, cpu_per_wall=cpu_ratio.get(i), key=i)
                rows.append(s)
                print(f"  {s['impl']}: {s['step_s'] * 1e3:.1f} ms / guided step", flush=True)

        # --- the table -------------------------------------------------------------------------
        print()
        print("| implementation | threads | ms / forward | ms / guided step | DDIM-50 sample s | "
              "DDPM-1000 s (extrapolated) | real-time factor (DDIM-50) | step speed vs PyTorch batched | "
              "GFLOP/s | % of GEMM probe | CPU-ms / guided step |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for s in rows:
            base = next((r for r in rows if r["key"] == "batched" and r["threads"] == (s["threads"] or threads[0])),
                        None)
            gf = step_flops / s["step_s"] / 1e9
            s["gflops"] = gf
            s["vs_torch_batched"] = base["step_s"] / s["step_s"] if base else None
            s["rtf_ddim50"] = SECONDS / s["ddim50_s"]
            pct = f"{100 * gf / s['probe_gflops']:.0f}%" if s["probe_gflops"] else "—"
            print(f"| {s['impl']} | {s['threads'] or '—'} | {s['forward_s'] * 1e3:.1f} | {s['step_s'] * 1e3:.1f} | "
                  f"{s['ddim50_s']:.2f} | {s['ddpm1000_s_extrapolated']:.0f} | {s['rtf_ddim50']:.2f} | "
                  f"{s['vs_torch_batched']:.2f}× | {gf:.1f} | {pct} | {s['cpu_step_s'] * 1e3:.0f} |")
        print()
        print(f"per guided step = (t(K={K_HI}) - t(K={K_LO})) / {K_HI - K_LO}, best of {args.repeats}; "
              "per forward = half of it; DDIM-50 measured once (CLI: the whole process, model load and "
              "files included; PyTorch: the sampling loop); DDPM-1000 = fixed + 1000 × step, extrapolated; "
              "CPU-ms = the same difference of CPU time (all threads; spinning included), a load-robust "
              "view of the work at 1 thread.")
        for s in rows:
            extra = f", CPU time / wall at K={K_HI} {s['cpu_per_wall']:.2f}" if s.get("cpu_per_wall") else ""
            print(f"  {s['impl']} ({s['threads'] or '—'} thr.): fixed cost {s['fixed_s']:.2f} s"
                  f" (t(K={K_LO}) {s['times'][K_LO]:.2f} s, t(K={K_HI}) {s['times'][K_HI]:.2f} s){extra}")
        results["rows"] = rows

        # --- agreement ---------------------------------------------------------------------------
        print()
        print(f"agreement (rel L2 of the motion, same noise and prosody; bar {BAR:g}):")
        n0 = threads[0]
        checks = []
        for k in (K_HI, K_SAMPLE):
            ref = outputs[f"batched_t{n0}_k{k}"]
            checks.append((f"s2m CLI CPU ({n0} thr.) vs PyTorch batched, DDIM-{k}", outputs[f"cpu_t{n0}_k{k}"], ref, BAR))
            checks.append((f"PyTorch two-pass vs batched, DDIM-{k}", outputs[f"two-pass_t{n0}_k{k}"], ref, None))
            if gpu:
                checks.append((f"s2m CLI GPU vs PyTorch batched, DDIM-{k} (bar {GPU_BAR:g})",
                               outputs[f"gpu_t{n0}_k{k}"], ref, GPU_BAR))
        for n in threads[1:]:
            checks.append((f"s2m CLI CPU {n} thr. vs {n0} thr., DDIM-{K_HI}", outputs[f"cpu_t{n}_k{K_HI}"],
                           outputs[f"cpu_t{n0}_k{K_HI}"], BAR))
        for name, a, b, bar in checks:
            r = rel_l2(a, b)
            bad = bar is not None and not r <= bar
            failed |= bad
            print(f"  {name}: {r:.2e}{'  OVER THE BAR' if bad else ''}")
            results["checks"].append({"name": name, "rel_l2": r, "bar": bar})

        # --- memory --------------------------------------------------------------------------------
        if not args.no_memory:
            print()
            long_audio = work / "speech10min.wav"
            write_wav(long_audio, speech_like(600.0, seed=2))
            use_time = Path("/usr/bin/time").exists()
            how = "/usr/bin/time -v, Maximum resident set size" if use_time else "wait4 ru_maxrss"
            print(f"peak resident memory of `s2m generate --device cpu --sampler ddim --steps 2` ({args.preset} model; {how}):")
            env = cli_env(threads[0])
            for label, path in (("10 s", audio), ("10 min", long_audio)):
                a = ["generate", str(path), "--model", str(model_path), "-o", str(work / "mem.npy"),
                     "--device", "cpu", "--sampler", "ddim", "--steps", "2", "--quiet"]
                r = run_cli(a, env, time_v=use_time)
                mib = r["maxrss_kib"] / 1024
                print(f"  {label} ({path.stat().st_size / 1e6:.1f} MB WAV): {mib:.1f} MiB peak RSS, {r['wall']:.1f} s wall")
                results["memory"][label] = {"peak_rss_mib": mib, "wall_s": r["wall"],
                                            "wav_mb": path.stat().st_size / 1e6}
        info["load_avg_end"] = os.getloadavg()
        print()
        print(f"load average at the end {info['load_avg_end'][0]:.2f} (the machine may be shared: "
              "best-of timings reduce, not remove, that noise)")
        if args.json:
            args.json.write_text(json.dumps(results, indent=2, default=str))
        if failed:
            print("FAILED: an output is over the agreement bar", file=sys.stderr)
            return 1
        return 0
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
