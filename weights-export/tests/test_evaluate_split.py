"""`evaluate` / `timing` `--split beat2-csv`: the csv's test takes are scored (`--eval-on val`: its
val takes), its train takes are the training split (FGD's autoencoder, the real-motion envelope,
timing's real reference); the default split is unchanged; a bad csv is a clear error.

A tiny BEAT2-layout folder this module writes (six 5-7 s takes, two speakers), the tiny fixture
model, 1 sample of DDIM-2, a 2-step autoencoder; espeak-ng's renditions are replaced by a
synthetic signal (the unseen rows are not what this checks). In-process through `cli.main`.
"""

import json

import numpy as np
import pytest

from s2m_export import audio, cli
from s2m_export.data import beat2
from s2m_export.data import windows as win
from s2m_export.evaluate import autoencoder as aem
from s2m_export.evaluate import metrics as M
from s2m_export.evaluate import run as R
from s2m_export.export import load

from conftest import ROOT

MODEL = ROOT / "tests" / "fixtures" / "model_tiny.safetensors"
FPS, SR = 30, 16000
# take -> (frames, type in the csv). The default split holds out each speaker's longest take
# (scott 0_1_1, a csv train take; lawrence 1_1_1, an additional one): disjoint from the csv's
# test takes and its val take, so each split's scored clips say which split was used.
TAKES = {
    "2_scott_0_1_1": (200, "train"),
    "2_scott_0_2_2": (160, "val"),
    "2_scott_0_3_3": (170, "test"),
    "4_lawrence_0_1_1": (160, "train"),
    "4_lawrence_0_2_2": (165, "test"),
    "4_lawrence_1_1_1": (190, "additional"),
}
CSV_TEST = ["val lawrence/4_lawrence_0_2_2", "val scott/2_scott_0_3_3"]
CSV_VAL = ["val scott/2_scott_0_2_2"]
CSV_TRAIN = ["lawrence/4_lawrence_0_1_1", "scott/2_scott_0_1_1"]
DEFAULT_VAL = ["val lawrence/4_lawrence_1_1_1", "val scott/2_scott_0_1_1"]
# Toy audio gives nan beat alignments (numpy warns); not what this module checks.
pytestmark = pytest.mark.filterwarnings("ignore:Mean of empty slice",
                                        "ignore:Degrees of freedom")

FAST = ["--steps", "2", "--samples", "1", "--ae-steps", "2", "--voices", "en-us+m3",
        "--text", "Hi.", "--threads", "1"]


def _csv_text(takes=TAKES) -> str:
    return "id,type\n" + "".join(f"{k},{t}\n" for k, (_, t) in takes.items())


@pytest.fixture(scope="module")
def beat2_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("beat2")
    (root / "smplxflame_30").mkdir()
    (root / "wave16k").mkdir()
    rng = np.random.default_rng(0)
    for name, (frames, _) in TAKES.items():
        poses = (0.02 * np.cumsum(rng.standard_normal((frames, 165)), axis=0)).astype(np.float32)
        np.savez(root / "smplxflame_30" / f"{name}.npz", poses=poses,
                 trans=np.zeros((frames, 3), np.float32), betas=np.zeros(300, np.float32),
                 mocap_frame_rate=np.array(30))
        t = np.arange(frames * SR // FPS) / SR
        a = 0.3 * np.clip(np.sin(2 * np.pi * 4 * t), 0, None) ** 2 * rng.standard_normal(len(t))
        audio.write_wav(root / "wave16k" / f"{name}.wav", a.astype(np.float32), SR)
    (root / "train_test_split.csv").write_text(_csv_text())
    return root


@pytest.fixture
def spied(monkeypatch):
    """No espeak-ng (a synthetic rendition); records the FGD autoencoder's training windows."""
    seen = {}

    def render(style, text, voice="en-us+m3"):
        return (0.1 * np.sin(2 * np.pi * 180 * np.arange(3 * SR) / SR)).astype(np.float32)

    def train_ae(windows, **kw):
        seen["ae_windows"] = windows
        return real_train_ae(windows, **kw)

    real_train_ae = aem.train_ae
    monkeypatch.setattr(R, "render_style", render)
    monkeypatch.setattr(R.aem, "train_ae", train_ae)
    return seen


def _evaluate(args, out, capsys) -> dict:
    rc = cli.main(["evaluate", "--model", str(MODEL), *args, "--out", str(out), *FAST])
    err = capsys.readouterr().err
    assert rc == 0, err
    return json.loads((out / "metrics.json").read_text())


def _ae_windows_of(clips) -> np.ndarray:
    m = load(MODEL)
    mean, std = m.motion_mean.numpy(), m.motion_std.numpy()
    return aem.windows_of([(c.motion - mean) / std for c in clips], stride=4)


def _envelope_of(clips) -> dict:
    st = [M.part_stats(c.motion) for c in clips if c.seconds >= 5]
    return {p: {k: [min(s[p][k] for s in st), max(s[p][k] for s in st)]
                for k in ("speed", "range", "jitter", "autocorr5")} for p in M.PARTS}


def _assert_envelope(res, clips):
    want = _envelope_of(clips)
    for p in M.PARTS:
        for k, (lo, hi) in want[p].items():
            assert res["real_envelope"][p][k] == pytest.approx([lo, hi], rel=1e-12), (p, k)


def test_evaluate_beat2_csv_scores_the_test_takes(beat2_dir, tmp_path, spied, capsys):
    clips = beat2.load_dir(beat2_dir)
    train = [c for c in clips if f"{c.speaker}/{c.name}" in CSV_TRAIN]
    res = _evaluate(["--beat2", str(beat2_dir), "--split", "beat2-csv"], tmp_path / "test", capsys)
    assert list(res["validation"]) == CSV_TEST
    sp = res["split"]
    assert sp["method"] == "beat2-csv" and sp["evaluated"] == "test"
    assert sp["csv"] == [str(beat2_dir / "train_test_split.csv")]
    assert sp["train"] == CSV_TRAIN and sp["held_out"] == [k[4:] for k in CSV_TEST]
    assert sp["counts"] == {"train": 2, "val": 1, "test": 2, "additional": 1}
    # the autoencoder trained on exactly the csv's train takes, the envelope is theirs
    np.testing.assert_array_equal(spied["ae_windows"], _ae_windows_of(
        sorted(train, key=lambda c: (c.speaker, c.name))))
    _assert_envelope(res, train)
    md = (tmp_path / "test" / "metrics.md").read_text()
    assert "Split: beat2-csv (" in md and "its 2 `test` take(s); its 2 `train` take(s)" in md

    # --eval-on val: the csv's val take; the training split stays its train takes
    res = _evaluate(["--beat2", str(beat2_dir), "--split-csv",
                     str(beat2_dir / "train_test_split.csv"), "--eval-on", "val"],
                    tmp_path / "val", capsys)
    assert list(res["validation"]) == CSV_VAL
    assert res["split"]["evaluated"] == "val" and res["split"]["train"] == CSV_TRAIN


def test_evaluate_default_split_unchanged(beat2_dir, tmp_path, spied, capsys):
    """No --split: each speaker's longest take is scored whatever the csv says, the
    autoencoder trains on the rest and the envelope spans every loaded clip, as before."""
    clips = beat2.load_dir(beat2_dir)
    train, val = win.split(clips)
    assert [f"val {c.speaker}/{c.name}" for c in val] == DEFAULT_VAL
    res = _evaluate(["--beat2", str(beat2_dir)], tmp_path / "default", capsys)
    assert list(res["validation"]) == DEFAULT_VAL
    assert res["split"]["method"] == "longest" and res["split"]["held_out"] == \
        [k[4:] for k in DEFAULT_VAL]
    np.testing.assert_array_equal(spied["ae_windows"], _ae_windows_of(train))
    _assert_envelope(res, clips)
    assert "Split: longest" in (tmp_path / "default" / "metrics.md").read_text()
    # --split longest says the same
    res2 = _evaluate(["--beat2", str(beat2_dir), "--split", "longest"], tmp_path / "longest",
                     capsys)
    assert res2["summary"] == res["summary"] and res2["validation"] == res["validation"]


def _takes_without(name):
    return {k: v for k, v in TAKES.items() if k != name}


@pytest.mark.parametrize("csv_text,args,match", [
    (_csv_text(_takes_without("2_scott_0_2_2")), [], "{csv}: does not list 1 loaded clip(s): "
     "scott/2_scott_0_2_2"),
    (_csv_text().replace(",val\n", ",valid\n"), [],
     "{csv}:3: 2_scott_0_2_2: type 'valid' is not one"),
    ("name,split\n2_scott_0_1_1,train\n", [], "{csv}: expected the columns `id,type`"),
    (_csv_text().replace(",test\n", ",additional\n"), [], "{csv}: no loaded clip is a `test` "
     "take (--eval-on test)"),
    (_csv_text().replace(",train\n", ",val\n"), [], "{csv}: no loaded clip is a `train` take"),
    (None, ["--split", "longest"], "--split-csv needs --split beat2-csv"),
])
def test_evaluate_bad_split_is_a_clear_error(beat2_dir, tmp_path, capsys, csv_text, args, match):
    csv = tmp_path / "split.csv"
    csv.write_text(_csv_text() if csv_text is None else csv_text)
    out = tmp_path / "out"
    for cmd in ("evaluate", "timing"):
        rc = cli.main([cmd, "--model", str(MODEL), "--beat2", str(beat2_dir), "--split-csv",
                       str(csv), *args, "--out", str(out)])
        err = capsys.readouterr().err
        assert rc == 1 and f"error: {match.format(csv=csv)}" in err, err
        assert not out.exists()


def test_eval_on_needs_beat2_csv(beat2_dir, tmp_path, capsys):
    rc = cli.main(["evaluate", "--model", str(MODEL), "--beat2", str(beat2_dir), "--eval-on",
                   "test", "--out", str(tmp_path / "out")])
    assert rc == 1 and "error: --eval-on needs --split beat2-csv" in capsys.readouterr().err
    rc = cli.main(["evaluate", "--model", str(MODEL), "--beat2", str(tmp_path), "--split",
                   "beat2-csv", "--out", str(tmp_path / "out")])
    assert rc == 1 and "error:" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_timing_beat2_csv_times_the_test_takes(beat2_dir, tmp_path, capsys):
    base = ["timing", "--model", str(MODEL), "--beat2", str(beat2_dir), "--steps", "2",
            "--seeds", "1", "--no-style", "--long-seconds", "0", "--threads", "1"]
    for args, inputs, real in (
            (["--split", "beat2-csv"], CSV_TEST, CSV_TRAIN),
            (["--split", "beat2-csv", "--eval-on", "val"], CSV_VAL, CSV_TRAIN),
            ([], DEFAULT_VAL, sorted(f"{c.speaker}/{c.name}"
                                     for c in beat2.load_dir(beat2_dir)))):
        out = tmp_path / "-".join(args or ["default"])
        rc = cli.main(base + args + ["--out", str(out)])
        assert rc == 0, capsys.readouterr().err
        res = json.loads((out / "timing.json").read_text())
        assert list(res["inputs"]) == inputs
        assert sorted(res["real"]) == sorted(real)
        assert res["split"]["method"] == ("beat2-csv" if args else "longest")
        assert "Split: " in (out / "timing.md").read_text()
