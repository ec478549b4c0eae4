"""`python -m s2m_export pretrain-encoder` and `python -m s2m_export train`: from data folders
to an exported model file (the glue between data, the two trainers and export)."""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from ..config import EcapaConfig, preset
from ..data import beat2, talkshow
from ..data import windows as win
from ..data.clip import Clip
from ..ecapa_tdnn import ECAPA_TDNN
from ..export import S2MModel, randomize_, save
from ..mdm import MDM
from . import denoiser as dn
from . import prosody

TALKSHOW_LICENCE = ("non-commercial research use only (TalkSHOW data terms, Max Planck "
                    "Institute for Intelligent Systems); not MIT/Apache")


def log(msg: str) -> None:
    if int(os.environ.get("RANK", "0")) == 0:
        print(msg, file=sys.stderr, flush=True)


def load_sources(talkshow_dirs: list[str], beat2_dirs: list[str]) -> list[Clip]:
    clips: list[Clip] = []
    for d in talkshow_dirs:
        clips += talkshow.load_dir(d)
    for d in beat2_dirs:
        clips += beat2.load_dir(d)
    if not clips:
        raise ValueError("no data: give --talkshow DIR and/or --beat2 DIR")
    return clips


@dataclasses.dataclass
class Split:
    """`resolve_split`'s answer: the loaded clips by part, for `train`, `evaluate` and `timing`
    alike."""
    method: str  # "longest" or "beat2-csv"
    parts: dict[str, list[Clip]]  # longest: train, val; beat2-csv: every win.SPLIT_TYPES type
    files: list[Path]  # the split files read (beat2-csv)
    rows: int  # their rows (beat2-csv)
    note: str  # the words for a model's provenance


def resolve_split(a, clips: list[Clip]) -> Split:
    """The split `--split` / `--split-csv` ask for: `longest` (the documented split,
    `win.split`) or `beat2-csv` (BEAT2's train_test_split.csv, `win.split_csv`). The csv is
    `--split-csv PATH` (which implies beat2-csv), else `train_test_split.csv` in every
    `--beat2` root (rows merged; a take with two types is refused). beat2-csv needs a loaded
    `train` take."""
    how = getattr(a, "split", None) or ("beat2-csv" if getattr(a, "split_csv", None)
                                        else "longest")
    if how == "longest":
        if getattr(a, "split_csv", None):
            raise ValueError("--split-csv needs --split beat2-csv (or no --split)")
        train, val = win.split(clips)
        return Split("longest", {"train": train, "val": val}, [], 0,
                     "split: longest clip per speaker held out")
    if how != "beat2-csv":
        raise ValueError(f"unknown --split {how!r} ({', '.join(win.SPLIT_CHOICES)})")
    paths = [Path(a.split_csv)] if a.split_csv else \
        [Path(d) / "train_test_split.csv" for d in a.beat2]
    if not paths:
        raise ValueError("--split beat2-csv needs --split-csv PATH or a --beat2 DIR holding "
                         "train_test_split.csv")
    rows: dict[str, str] = {}
    for p in paths:
        for take, kind in win.read_split_csv(p).items():
            if rows.get(take, kind) != kind:
                raise ValueError(f"{p}: {take} is {kind} here but {rows[take]} in an earlier "
                                 "split file")
            rows[take] = kind
    where = " + ".join(map(str, paths))
    parts = win.split_csv(clips, rows, where)
    if not parts["train"]:
        raise ValueError(f"{where}: no loaded clip is a `train` take")
    return Split("beat2-csv", parts, paths, len(rows),
                 f"split: BEAT2 {', '.join(p.name for p in paths)}")


def split_clips(a, clips: list[Clip]) -> tuple[list[Clip], list[Clip], str]:
    """(train, validation, a description for the provenance) by `--split` (`resolve_split`):
    with beat2-csv, the csv's `train` takes train and its `val` takes validate; `test` and
    `additional` takes are not used."""
    s = resolve_split(a, clips)
    if s.method == "beat2-csv":
        log(f"split {' + '.join(map(str, s.files))}: "
            + ", ".join(f"{len(v)} {k}" for k, v in s.parts.items())
            + f" of the loaded clips ({s.rows} rows; test and additional takes are not used)")
    return s.parts["train"], s.parts["val"], s.note


def add_split_args(p, split_help: str) -> None:
    """`--split` and `--split-csv` (`resolve_split`), for train, pretrain-encoder, evaluate and
    timing; `split_help` says what the parts are used for."""
    p.add_argument("--split", default=None, choices=win.SPLIT_CHOICES, help=split_help)
    p.add_argument("--split-csv", default=None, metavar="PATH",
                   help="the split file for --split beat2-csv (implies it; default: "
                        "train_test_split.csv in each --beat2 root)")


def git_commit() -> str:
    try:
        r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                           text=True, check=False, cwd=Path(__file__).parent)
        return r.stdout.strip()
    except OSError:
        return ""


def encoder_config(name: str) -> EcapaConfig:
    return preset(name).prosody_encoder


def cmd_pretrain_encoder(a) -> int:
    torch.set_num_threads(a.threads or torch.get_num_threads())
    clips = load_sources(a.talkshow, a.beat2)
    train, _val, _ = split_clips(a, clips)
    cfg = encoder_config(a.model_preset)
    t0 = time.time()
    log(f"prosody corpus: {a.espeak} espeak utterances + {len(train)} real training clips")
    items = prosody.build_corpus(a.espeak, a.seed, train, teacher=a.teacher != "none", log=log)
    log(f"  {len(items)} items in {time.time() - t0:.0f} s")
    enc, gm, gs, report = prosody.pretrain(cfg, items, a.steps, a.batch, a.lr, a.seed, log=log)
    report["teacher"] = a.teacher
    report["minutes"] = round((time.time() - t0) / 60, 1)
    Path(a.output).parent.mkdir(parents=True, exist_ok=True)
    prosody.save_encoder(enc, gm, gs, cfg, report, a.output)
    log(prosody.report_json(report))
    print(f"wrote {a.output}")
    return 0


def _encoder(a, cfg_name: str, seed: int):
    if a.encoder == "random":
        # For toy runs: a randomly initialised (frozen) encoder with unit gcmvn.
        cfg = encoder_config(cfg_name)
        enc = ECAPA_TDNN(cfg)
        # `seed`, not `a.seed`: the train flags default to None (the preset's value wins).
        randomize_(enc, torch.Generator().manual_seed(seed))
        enc.eval()
        return enc, torch.full((80,), 10.0), torch.full((80,), 3.0), {"encoder": "random"}, cfg
    if str(a.encoder).endswith(".safetensors"):
        # An encoder-only file from `convert-seamless --encoder-only` (SeamlessExpressive's
        # pretrained encoder and gcmvn: the paper's setup), or a full s2m model file.
        from ..convert_seamless import load_encoder as load_seamless
        from ..export import load as load_model

        try:
            enc, gm, gs = load_seamless(a.encoder)
        except ValueError:
            m = load_model(a.encoder)
            enc, gm, gs = m.prosody_encoder, m.gcmvn_mean, m.gcmvn_std
        return enc, gm, gs, {"encoder": str(a.encoder)}, enc.cfg
    enc, gm, gs, report = prosody.load_encoder(a.encoder)
    return enc, gm, gs, report, enc.cfg


def _init_model(path: str, train, tc, log) -> tuple[dict, tuple[np.ndarray, np.ndarray]]:
    """The denoiser weights and the motion normalisation of model file `path` (`train
    --init`). The fine-tune keeps that normalisation: the weights were trained in it, whatever
    data this run adds (and a model made before the statistics included the mirrored copies
    continues in its own). How far this run's own statistics are from it is logged."""
    from ..export import load as load_model

    m = load_model(path)
    mean, std = m.motion_mean.numpy().astype(np.float32), m.motion_std.numpy().astype(np.float32)
    own_mean, own_std = dn.normalisation_stats(train, tc)
    if mean.shape != own_mean.shape:
        raise ValueError(f"--init {path}: its motion has {mean.shape[0]} values a frame, this "
                         f"run's data {own_mean.shape[0]}")
    log(f"--init {path}: keeping its motion normalisation (this run's own statistics differ by "
        f"max |mean| {np.abs(own_mean - mean).max():.3g}, max std ratio "
        f"{np.max(np.maximum(own_std / std, std / own_std)):.3g})")
    return m.denoiser.state_dict(), (mean, std)


def cmd_train(a) -> int:
    tc = dn.TrainConfig(**dn.PRESETS[a.preset]) if a.preset else dn.TrainConfig()
    for f in dataclasses.fields(tc):
        v = getattr(a, f.name, None)
        if v is not None:
            setattr(tc, f.name, v)
    if a.threads:
        torch.set_num_threads(a.threads)
    clips = load_sources(a.talkshow, a.beat2)
    train, val, split_note = split_clips(a, clips)
    train = dn.training_clips(train, tc, log=log)
    log(f"train: {[c.speaker + '/' + c.name for c in train]}")
    log(f"validation: {[c.speaker + '/' + c.name for c in val]}")
    enc, gm, gs, enc_report, enc_cfg = _encoder(a, tc.model_preset, tc.seed)
    for p in enc.parameters():
        p.requires_grad_(False)
    lengths = [int(x) for x in tc.lengths.split(",")]
    max_frames = max(lengths)
    init, stats = _init_model(a.init, train, tc, log) if a.init else (None, None)
    prepared = dn.prepare(train, enc, gm, gs, tc, log=log, stats=stats)
    log(f"{prepared.n_windows} training windows; config {json.dumps(dataclasses.asdict(tc))}")
    out = Path(a.out)
    result = dn.train(tc, prepared, enc_cfg.embed_dim, max_frames, out,
                      resume=a.resume, init=init, log=log, mfa_channels=enc_cfg.channels[-1])
    if result["rank"] != 0:
        return 0
    cfg = dn.model_config_for(tc, result["denoiser_config"], enc_cfg, max_frames)
    cfg.provenance.data = (a.data_description or
                           f"{len(train)} training clips ({sum(c.seconds for c in train):.0f} s): "
                           + ", ".join(sorted({c.speaker for c in train}))
                           + f"; validation: {', '.join(c.speaker + '/' + c.name for c in val)}"
                           + f"; {split_note}")
    cfg.provenance.licence = a.licence or (TALKSHOW_LICENCE if a.talkshow else "see data")
    cfg.provenance.date = datetime.date.today().isoformat()
    cfg.provenance.command = "python -m s2m_export " + " ".join(sys.argv[1:]) \
        if a.command_line is None else a.command_line
    cfg.provenance.seed = tc.seed
    cfg.provenance.torch_version = torch.__version__.split("+")[0]
    cfg.provenance.commit = git_commit()
    den = MDM(result["denoiser_config"])
    den.load_state_dict(result["ema"])
    model = S2MModel(cfg=cfg, prosody_encoder=enc, denoiser=den, gcmvn_mean=gm.float(),
                     gcmvn_std=gs.float(),
                     motion_mean=torch.from_numpy(prepared.motion_mean),
                     motion_std=torch.from_numpy(prepared.motion_std)).eval()
    path = out / "model.safetensors"
    tmp = path.with_suffix(".tmp")
    save(model, tmp)
    os.replace(tmp, path)
    (out / "train_report.json").write_text(json.dumps({
        "train_config": dataclasses.asdict(tc), "steps": result["step"], "world": result["world"],
        "encoder": enc_report, "windows": prepared.n_windows, "split": split_note,
        "final_loss": result["history"][-1] if result["history"] else None}, indent=2))
    print(f"wrote {path} after {result['step']} steps")
    return 0


def add_parsers(sub) -> None:
    def data_args(p):
        p.add_argument("--talkshow", action="append", default=[], metavar="DIR",
                       help="TalkSHOW root (<speaker>/<clip>/ or <speaker>/<video>/<clip>/), "
                            "with hand_component.json")
        p.add_argument("--beat2", action="append", default=[], metavar="DIR",
                       help="BEAT2 root (smplxflame_30/ + wave16k/)")
        add_split_args(p, "train/validation split: longest (default: each speaker's longest "
                          "clip of >= 5 s validates) or beat2-csv (BEAT2's "
                          "train_test_split.csv: train takes train, val takes validate, test "
                          "and additional takes are not used; every loaded clip must be listed)")
        p.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")

    e = sub.add_parser("pretrain-encoder", help="pretrain the prosody encoder")
    data_args(e)
    e.add_argument("--model-preset", default="demo", choices=["tiny", "demo", "paper"])
    e.add_argument("--espeak", type=int, default=1500, help="espeak-ng utterances to synthesise")
    e.add_argument("--teacher", default="resemblyzer", choices=["resemblyzer", "none"])
    e.add_argument("--steps", type=int, default=600)
    e.add_argument("--batch", type=int, default=32)
    e.add_argument("--lr", type=float, default=2e-3)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("-o", "--output", required=True, help="encoder checkpoint (.pt)")
    e.set_defaults(fn=cmd_pretrain_encoder)

    t = sub.add_parser("train", help="train the denoiser and export a model file")
    data_args(t)
    t.add_argument("--preset", default=None, choices=sorted(dn.PRESETS),
                   help="training preset (paper, cpu-demo, toy); flags override its values")
    t.add_argument("--encoder", required=True,
                   help="the frozen prosody encoder: a checkpoint from pretrain-encoder (.pt), an "
                        "encoder-only file from `convert-seamless --encoder-only` or a model file "
                        "(.safetensors), or `random` (toy runs)")
    t.add_argument("--out", required=True, help="run folder: checkpoint.pt, loss.png, model")
    t.add_argument("--resume", default=None, help="checkpoint.pt to continue from")
    t.add_argument("--init", default=None, metavar="MODEL",
                   help="start from this model file's denoiser weights (its EMA weights, with a "
                        "fresh optimiser and step 0), e.g. to train an exported model further")
    t.add_argument("--licence", default=None)
    t.add_argument("--data-description", default=None)
    t.add_argument("--command-line", default=None, help=argparse_suppress())
    for f in dataclasses.fields(dn.TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            t.add_argument(flag, dest=f.name, default=None, action="store_true")
            t.add_argument("--no-" + f.name.replace("_", "-"), dest=f.name, action="store_false")
        else:
            typ = {"int": int, "float": float, "str": str}.get(str(f.type), str)
            t.add_argument(flag, dest=f.name, type=typ, default=None,
                           help=f"(default {f.default})")
    t.set_defaults(fn=cmd_train)
    add_finalize_parser(sub)


def argparse_suppress():
    import argparse

    return argparse.SUPPRESS


def metrics_summary(res: dict) -> str:
    """One line for `provenance.metrics` (shown by `s2m info`) from an evaluate result."""
    s = res["summary"]
    v = list(res["validation"].values())

    def ratio(p):
        return sum(r["generated"][p]["speed"] / r["real"][p]["speed"] for r in v) / len(v)

    ac = {p: sum(r["generated"][p]["autocorr5"] for r in v) / len(v) for p in ("body", "hands")}
    ec = res["config"]
    return (f"validation clips, {ec['sampler']}-{ec['steps']}, CFG {ec['guidance']}: "
            f"FGD {s['FGD']:.2f} (own autoencoder, not comparable to published FGD), "
            f"Var {s['Var']:.4f}, MaxV {s['MaxV']:.3f} (real {s['MaxV_real']:.3f}), "
            f"speed gen/real body {ratio('body'):.2f} hands {ratio('hands'):.2f}, "
            f"lag-5 autocorr body {ac['body']:.2f} hands {ac['hands']:.2f}, "
            f"beat align {s['beat_align']:.3f} (real {s['beat_align_real']:.3f})")


def cmd_finalize(a) -> int:
    """Copy a trained model with its evaluation summary and final provenance into place
    (without `--metrics`, the file's metrics summary stays as it is)."""
    from ..export import load

    model = load(a.model)
    p = model.cfg.provenance
    if a.metrics:
        p.metrics = metrics_summary(json.loads(Path(a.metrics).read_text()))
    if a.command_line:
        p.command = a.command_line
    if a.data_description:
        p.data = a.data_description
    out = Path(a.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    save(model, tmp, half=a.half)
    os.replace(tmp, out)
    print(f"wrote {out}\nmetrics: {p.metrics}")
    return 0


def add_finalize_parser(sub) -> None:
    f = sub.add_parser("finalize", help="stamp a trained model with its metrics and provenance")
    f.add_argument("model")
    f.add_argument("--metrics", default=None,
                   help="metrics.json from evaluate (default: keep the file's metrics summary)")
    f.add_argument("--command-line", default=None, help="the training command to record")
    f.add_argument("--data-description", default=None)
    f.add_argument("--half", action="store_true",
                   help="store the networks' weights in float16 (the statistics stay float32)")
    f.add_argument("-o", "--output", required=True)
    f.set_defaults(fn=cmd_finalize)
