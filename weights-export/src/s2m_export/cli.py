"""`python -m s2m_export <command>`: export, make-fixtures, convert-seamless, info, noise."""

from __future__ import annotations

import argparse
import datetime
import json
import sys


def _cmd_export(a: argparse.Namespace) -> int:
    from .export import make_random_config, random_model, save

    if not a.random:
        print("export: only --random is implemented (training is not part of this package)",
              file=sys.stderr)
        return 2
    date = a.date or datetime.date.today().isoformat()
    command = f"python -m s2m_export export --random --preset {a.preset} --seed {a.seed}"
    if a.date:
        command += f" --date {a.date}"
    cfg = make_random_config(a.preset, a.seed, date, command)
    model = random_model(cfg, a.seed)
    save(model, a.output)
    print(f"wrote {a.output} (preset {a.preset}, seed {a.seed})")
    return 0


def _cmd_make_fixtures(a: argparse.Namespace) -> int:
    from .make_fixtures import describe, make_fixtures

    paths = make_fixtures(a.out)
    print(describe(paths))
    return 0


def _cmd_convert(a: argparse.Namespace) -> int:
    from .convert_seamless import convert

    convert(a.checkpoint, a.output, denoiser=a.denoiser, date=a.date,
            encoder_only=a.encoder_only, trust_pickle=a.trust_pickle)
    print(f"wrote {a.output}")
    return 0


def _cmd_info(a: argparse.Namespace) -> int:
    from .export import read

    tensors, meta = read(a.file)
    cfg = json.loads(meta.get("config", "{}"))
    print(json.dumps({k: v for k, v in meta.items() if k != "config"}))
    print(json.dumps(cfg, indent=2))
    n = sum(t.numel() for t in tensors.values())
    print(f"{len(tensors)} tensors, {n} values")
    return 0


def _cmd_noise(a: argparse.Namespace) -> int:
    from .noise import normals

    for v in normals(a.seed, a.count, a.start):
        print(repr(float(v)))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m s2m_export")
    sub = p.add_subparsers(dest="command", required=True)

    e = sub.add_parser("export", help="write a model file (format v1)")
    e.add_argument("--random", action="store_true", help="random initialisation")
    e.add_argument("--preset", default="tiny", choices=["tiny", "demo", "paper"])
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--date", default=None, help="provenance date (default: today)")
    e.add_argument("-o", "--output", required=True)
    e.set_defaults(fn=_cmd_export)

    f = sub.add_parser("make-fixtures", help="write the golden fixtures")
    f.add_argument("--out", default="tests/fixtures")
    f.set_defaults(fn=_cmd_make_fixtures)

    c = sub.add_parser("convert-seamless", help="convert SeamlessExpressive's ECAPA-TDNN")
    c.add_argument("checkpoint")
    c.add_argument("-o", "--output", required=True)
    c.add_argument("--denoiser", default=None,
                   help="an s2m model file whose denoiser (and motion stats) to combine with")
    c.add_argument("--encoder-only", action="store_true",
                   help="write an encoder-only file (format s2m-encoder) instead")
    c.add_argument("--trust-pickle", action="store_true",
                   help="allow full unpickling (torch.load weights_only=False); trusted files only")
    c.add_argument("--date", default=None)
    c.set_defaults(fn=_cmd_convert)

    i = sub.add_parser("info", help="print a model file's metadata")
    i.add_argument("file")
    i.set_defaults(fn=_cmd_info)

    n = sub.add_parser("noise", help="print portable-generator normals")
    n.add_argument("--seed", type=int, default=0)
    n.add_argument("--count", type=int, default=8)
    n.add_argument("--start", type=int, default=0)
    n.set_defaults(fn=_cmd_noise)

    from .train.run import add_parsers as add_train_parsers

    add_train_parsers(sub)
    from .evaluate.run import add_parser as add_evaluate_parser

    add_evaluate_parser(sub)
    from .evaluate.timing import add_parser as add_timing_parser

    add_timing_parser(sub)
    from .evaluate.run import add_compare_parser

    add_compare_parser(sub)

    a = p.parse_args(argv)
    try:
        return a.fn(a)
    except (ValueError, OSError, KeyError) as exc:  # DataError is a ValueError
        print(f"error: {exc}", file=sys.stderr)
        return 1
