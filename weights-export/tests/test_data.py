"""Data loaders (TalkSHOW, BEAT2), windows/split/statistics, prosody features and espeak-ng.

Tests on the real clips read ../shared/data/talkshow-clips and skip when it is absent (a
failure with S2M_REQUIRE_DATA=1, as scripts/test.sh runs them). Every corrupted or synthetic
file is written under tmp_path; the shared data is only read.
"""

import dataclasses
import io
import json
import pickle
import re
import shutil
import wave

import numpy as np
import pytest
import torch

from s2m_export import audio, cli
from s2m_export.config import JOINT_NAMES, SMPLX_JOINTS
from s2m_export.data import beat2, clip as clip_mod, espeak, features, safe_pickle, talkshow
from s2m_export.data import windows as win
from s2m_export.data.clip import Clip, DataError
from s2m_export.train import denoiser as dn
from s2m_export.train.denoiser import mirror

from conftest import need_espeak, need_talkshow

FPS, SR = 30, 16000
# The documented split (weights-export/README, data/windows.py) on the 10 shared clips.
HELD_OUT = {("conan", "115563-00_01_35-00_01_45"), ("oliver", "214542-00_01_17-00_01_27")}
SHORT_CLIP = ("conan", "115700-00_01_40-00_01_42")  # 2 s, 95 kB: the one copied for corruption
TEN_S_CLIP = ("oliver", "214542-00_01_17-00_01_27")


def wav_seconds(path) -> float:
    with wave.open(str(path), "rb") as w:
        return w.getnframes() / w.getframerate()


# --------------------------------------------------------------------------- TalkSHOW, real


@pytest.fixture(scope="module")
def real_clips():
    return talkshow.load_dir(need_talkshow())


def test_talkshow_real_clips_load(real_clips):
    root = need_talkshow()
    assert len(real_clips) == 10
    speakers = [c.speaker for c in real_clips]
    assert {s: speakers.count(s) for s in set(speakers)} == {
        "chemistry": 1, "conan": 5, "oliver": 3, "seth": 1}
    for c in real_clips:
        wav = root / c.speaker / c.name / f"{c.name}.wav"
        assert c.source == str(root / c.speaker / c.name / f"{c.name}.pkl")
        assert c.motion.dtype == np.float32 and c.motion.ndim == 2 and c.motion.shape[1] == 129
        assert np.isfinite(c.motion).all()
        # exact: frames = wav seconds x 30 (the clips are whole seconds at 22 kHz)
        assert c.frames == round(wav_seconds(wav) * FPS), c.name
        assert c.audio.dtype == np.float32 and len(c.audio) == c.frames * SR // FPS
        # speech, not a zero pad: RMS over 1e-3 full scale
        assert float(np.sqrt(np.mean(c.audio.astype(np.float64) ** 2))) > 1e-3, c.name
        # motion, not a constant: some joint moves by more than 0.01 rad (std over frames)
        assert float(c.motion.std(axis=0).max()) > 0.01, c.name
    ten = [c for c in real_clips if wav_seconds(root / c.speaker / c.name / f"{c.name}.wav") == 10]
    assert len(ten) == 6 and all(c.frames == 300 and len(c.audio) == 160000 for c in ten)


def test_talkshow_real_pcm_audio_unchanged(real_clips):
    """The shared clips are 16-bit PCM: their audio is exactly what the standard-library decoder
    gave before the loaders read through soundfile (int16 / 32768, averaged, resampled)."""
    root = need_talkshow()
    for c in real_clips:
        wav = root / c.speaker / c.name / f"{c.name}.wav"
        with wave.open(str(wav), "rb") as w:
            assert w.getsampwidth() == 2, wav
        old = clip_mod.fit_audio(clip_mod.to_16k(*audio.read_wav(wav), str(wav)), c.frames,
                                 str(wav))
        np.testing.assert_array_equal(c.audio, old, err_msg=c.name)


def test_talkshow_real_split(real_clips):
    train, val = win.split(real_clips)
    assert {(c.speaker, c.name) for c in val} == HELD_OUT
    assert len(train) == 8 and not {(c.speaker, c.name) for c in train} & HELD_OUT


def test_talkshow_hands_and_body_independent(real_clips):
    """Motion columns recomputed here from the raw pickle and TalkSHOW's PCA basis."""
    root = need_talkshow()
    spk, name = TEN_S_CLIP
    c = next(c for c in real_clips if (c.speaker, c.name) == TEN_S_CLIP)
    basis = json.loads((root / "hand_component.json").read_text())
    with open(root / spk / name / f"{name}.pkl", "rb") as f:
        d = safe_pickle.load(f)

    def arr(k):
        v = d[k]
        return np.asarray(v.detach().cpu().numpy() if hasattr(v, "detach") else v, np.float64)

    body = arr("body_pose_axis")
    assert body.shape == (300, 63)
    for side, cols in (("left", slice(39, 84)), ("right", slice(84, 129))):
        pca = arr(f"{side}_hand_pose")
        assert pca.shape == (300, 12)
        hands = pca @ np.asarray(basis[side], np.float64)[:12]
        # max abs 1e-6 rad: float32 storage and a float32 matmul vs this float64 one
        assert np.abs(c.motion[:, cols] - hands).max() <= 1e-6, side
        assert hands.std(axis=0).max() > 0.01  # real finger motion, not a zero comparison
    # joint 3 (spine1) is body_pose_axis columns 3 (3 - 1) .. +2 = 6:9; exact copy
    np.testing.assert_array_equal(c.motion[:, 0:3], body[:, 6:9].astype(np.float32))
    # all 13 body joints (SPEC §6 order from config.py): joint j -> columns 3(j-1)..3(j-1)+2
    for k, j in enumerate(SMPLX_JOINTS[:13]):
        np.testing.assert_array_equal(c.motion[:, 3 * k:3 * k + 3],
                                      body[:, 3 * (j - 1):3 * j].astype(np.float32))


def test_talkshow_full_dataset_layout(tmp_path, real_clips):
    """`<speaker>/<video>/<clip>/<clip>.pkl` (TalkSHOW's own tree), the wav found beside the pkl
    under either name; a stray pkl less than three levels down is not a clip."""
    src = need_talkshow()
    root = tmp_path / "talkshow"
    picks = [("oliver", "214542-00_01_17-00_01_27", "214542"),
             ("seth", "98201-00_04_32-00_04_42", "98201")]
    for i, (spk, name, video) in enumerate(picks):
        d = root / spk / video / name
        d.mkdir(parents=True)
        shutil.copy(src / spk / name / f"{name}.pkl", d / f"{name}.pkl")
        wav_name = f"{name}.wav" if i == 0 else "audio.wav"  # the second: any name, alone
        shutil.copy(src / spk / name / f"{name}.wav", d / wav_name)
    shutil.copy(src / "hand_component.json", root / "hand_component.json")
    (root / "seth" / "stray.pkl").write_bytes(b"not a clip")
    clips = talkshow.load_dir(root)
    assert [(c.speaker, c.name) for c in clips] == [("oliver", picks[0][1]), ("seth", picks[1][1])]
    for c in clips:
        ref = next(r for r in real_clips if (r.speaker, r.name) == (c.speaker, c.name))
        # the same bytes give the same arrays, exactly
        np.testing.assert_array_equal(c.motion, ref.motion)
        np.testing.assert_array_equal(c.audio, ref.audio)


# --------------------------------------------------------------------- TalkSHOW, corrupted


@pytest.fixture
def one_clip(tmp_path):
    """A copy of the 2 s real clip: (root, pkl, wav, json, raw dict)."""
    src = need_talkshow()
    spk, name = SHORT_CLIP
    root = tmp_path / "ds"
    d = root / spk / name
    d.mkdir(parents=True)
    pkl, wav = d / f"{name}.pkl", d / f"{name}.wav"
    shutil.copy(src / spk / name / f"{name}.pkl", pkl)
    shutil.copy(src / spk / name / f"{name}.wav", wav)
    shutil.copy(src / "hand_component.json", root / "hand_component.json")
    with open(pkl, "rb") as f:
        raw = safe_pickle.load(f)
    return root, pkl, wav, root / "hand_component.json", raw


def _minimal(raw: dict) -> dict:
    return {k: np.array(raw[k]) for k in ("body_pose_axis", "left_hand_pose", "right_hand_pose")}


def _write_pkl(path, obj) -> None:
    path.write_bytes(pickle.dumps(obj, protocol=2))  # TalkSHOW's files are protocol 2


def test_talkshow_copy_loads(one_clip):
    """The control for the corruption cases below: the untouched copy and a re-pickled minimal
    dict both load, to the same motion."""
    root, pkl, wav, _, raw = one_clip
    (c,) = talkshow.load_dir(root)
    assert c.speaker == SHORT_CLIP[0] and c.frames == 60 and len(c.audio) == 32000
    _write_pkl(pkl, _minimal(raw))
    (c2,) = talkshow.load_dir(root)
    np.testing.assert_array_equal(c2.motion, c.motion)


def test_talkshow_list_wrapped_pickle(one_clip):
    """A pickle of [dict] (or a tuple, or a longer list: element 0 is used, as TalkSHOW's own
    mesh_dataset.py does) loads to the same motion as the bare dict - the real clip's dict,
    torch storages and all, through the restricted unpickler (a live payload in element 1 is
    still refused)."""
    root, pkl, _, _, raw = one_clip
    (bare,) = talkshow.load_dir(root)
    for obj in ([raw], (raw,), [raw, {"body_pose_axis": np.zeros((3, 63))}, "more"]):
        _write_pkl(pkl, obj)
        (c,) = talkshow.load_dir(root)
        np.testing.assert_array_equal(c.motion, bare.motion)
        np.testing.assert_array_equal(c.audio, bare.audio)

    class Payload:
        def __reduce__(self):
            import os

            return os.system, ("true",)

    _write_pkl(pkl, [raw, Payload()])
    with pytest.raises(DataError, match="system"):
        talkshow.load_dir(root)


def test_talkshow_hand_components_per_side():
    """Each side maps its own k PCA coefficients through the first k rows of its basis
    (TalkSHOW: 12 and 12); here 12 left and 6 right, float64 reference, abs 1e-6."""
    rng = np.random.default_rng(4)
    left_b, right_b = (rng.standard_normal((45, 45)).astype(np.float32) for _ in range(2))
    d = {"body_pose_axis": rng.standard_normal((5, 63)).astype(np.float32),
         "left_hand_pose": rng.standard_normal((5, 12)).astype(np.float32),
         "right_hand_pose": rng.standard_normal((5, 6)).astype(np.float32)}
    m = talkshow.motion_from_pkl(d, left_b, right_b, "mem.pkl")
    f64 = np.float64
    np.testing.assert_allclose(m[:, 39:84], d["left_hand_pose"].astype(f64) @ left_b[:12],
                               rtol=0, atol=1e-5)
    np.testing.assert_allclose(m[:, 84:129], d["right_hand_pose"].astype(f64) @ right_b[:6],
                               rtol=0, atol=1e-5)


def test_talkshow_float_stereo_wav(one_clip):
    """The clip's speech rewritten as a 22.05 kHz stereo IEEE-float WAV (format 3): read
    through soundfile, averaged in float32 and resampled with torchaudio's resampler, exactly
    (rtol = atol = 0)."""
    import soundfile
    import torchaudio.functional as taF

    root, _, wav, _, _ = one_clip
    x = (0.2 * np.random.default_rng(5).standard_normal((44100, 2))).astype(np.float32)
    soundfile.write(str(wav), x, 22050, subtype="FLOAT")
    assert _fmt_tag(wav) == 3
    (c,) = talkshow.load_dir(root)
    mono = ((x[:, 0] + x[:, 1]) / np.float32(2)).astype(np.float32)
    want = taF.resample(torch.from_numpy(mono), 22050, 16000).numpy()[:32000]
    np.testing.assert_array_equal(c.audio, want)


def _corrupt(kind: str, root, pkl, wav, js, raw):
    """Damage the copy one way; returns the path the error must name."""
    rng = np.random.default_rng(0)
    m = _minimal(raw)
    if kind == "truncated_pkl":
        pkl.write_bytes(pkl.read_bytes()[:1000])
    elif kind == "empty_pkl":
        pkl.write_bytes(b"")
    elif kind == "random_pkl":
        pkl.write_bytes(rng.bytes(5000))
    elif kind == "not_a_dict":
        _write_pkl(pkl, [m["body_pose_axis"]])  # a list, but its first element is no dict
    elif kind == "empty_list":
        _write_pkl(pkl, [])
    elif kind == "missing_body_pose_axis":
        del m["body_pose_axis"]
        _write_pkl(pkl, m)
    elif kind == "body_pose_axis_shape":
        m["body_pose_axis"] = m["body_pose_axis"][:, :60]
        _write_pkl(pkl, m)
    elif kind == "hand_frames":
        m["left_hand_pose"] = m["left_hand_pose"][:-1]
        _write_pkl(pkl, m)
    elif kind == "nan_motion":
        m["body_pose_axis"][5, 7] = np.nan  # joint 3's y -> motion frame 5, column 1
        _write_pkl(pkl, m)
    elif kind == "damaged_storage":
        # one digit of a torch storage key (CUDA tensors embedded by torch.save's legacy path):
        # torch's own loader fails with an AssertionError
        b = bytearray(pkl.read_bytes())
        key = re.search(rb"FloatStorage\nq.X\x0e\x00\x00\x00(\d{14})", bytes(b))
        assert key, "no embedded torch storage in the clip"
        b[key.end(1) - 1] = ord("0") if b[key.end(1) - 1] != ord("0") else ord("1")
        pkl.write_bytes(bytes(b))
    elif kind == "huge_length":
        # BINBYTES8 claiming 2^64 - 1 bytes: OverflowError inside the unpickler
        pkl.write_bytes(b"\x80\x04\x8e" + (2**64 - 1).to_bytes(8, "little"))
    elif kind == "wav_length":
        audio.write_wav(wav, 0.1 * rng.standard_normal(3 * SR), SR)  # 3 s for 2 s of motion
    elif kind == "wav_missing":
        wav.unlink()
        return pkl
    elif kind == "wav_garbage":
        wav.write_bytes(b"RIFF" + rng.bytes(400))
    elif kind == "hand_json_syntax":
        js.write_text('{"left": [[0.0, ')
    elif kind == "hand_json_shape":
        d = json.loads(js.read_text())
        d["left"] = d["left"][:44]
        js.write_text(json.dumps(d))
    elif kind == "hand_json_missing":
        js.unlink()
    else:
        raise AssertionError(kind)
    if kind.startswith("hand_json"):
        return js
    return wav if kind in ("wav_length", "wav_garbage") else pkl


CORRUPTIONS = ["truncated_pkl", "empty_pkl", "random_pkl", "damaged_storage", "huge_length",
               "not_a_dict", "empty_list", "missing_body_pose_axis",
               "body_pose_axis_shape", "hand_frames", "nan_motion", "wav_length", "wav_missing",
               "wav_garbage", "hand_json_syntax", "hand_json_shape", "hand_json_missing"]


@pytest.mark.parametrize("kind", CORRUPTIONS)
def test_talkshow_corrupt_file_is_a_data_error(one_clip, kind):
    bad = _corrupt(kind, *one_clip)
    with pytest.raises(DataError) as ei:
        talkshow.load_dir(one_clip[0])
    # the message names the offending file (full path)
    assert str(bad) in str(ei.value), str(ei.value)
    if kind == "nan_motion":
        assert "frame 5, column 1" in str(ei.value)


def test_talkshow_wav_length_tolerance(one_clip):
    """Up to 0.5 s of difference is trimmed/padded to the motion's length (frames x 16000/30)."""
    root, _, wav, _, _ = one_clip
    rng = np.random.default_rng(1)
    for seconds in (1.6, 2.4):  # 0.4 s short, 0.4 s long: accepted
        x = 0.1 * rng.standard_normal(int(seconds * SR))
        audio.write_wav(wav, x, SR)
        (c,) = talkshow.load_dir(root)
        assert len(c.audio) == 32000
        n = min(len(x), 32000)
        # the kept samples are the file's (16-bit rounding: max abs <= 0.5/32768)
        assert np.abs(c.audio[:n] - x[:n]).max() <= 0.5 / 32768 + 1e-7
        assert not c.audio[n:].any()  # zero padding


def test_restricted_unpickler_refuses_os_system(one_clip, tmp_path):
    """A pickle whose global is os.system: refused, and the command never runs."""
    root, pkl, _, _, raw = one_clip
    marker = tmp_path / "pwned"

    class Exploit:
        def __init__(self, path):
            self.path = path

        def __reduce__(self):
            import os

            return os.system, (f"touch {self.path}",)

    # Proof that the payload is live: plain pickle runs it (harmless: it creates a file).
    proof = tmp_path / "proof"
    pickle.loads(pickle.dumps(Exploit(proof), protocol=2))
    assert proof.exists()
    d = _minimal(raw)
    d["camera"] = Exploit(marker)
    _write_pkl(pkl, d)
    with pytest.raises(DataError) as ei:
        talkshow.load_dir(root)
    assert str(pkl) in str(ei.value) and "system" in str(ei.value)
    assert not marker.exists()
    # Two more callables a pickle could name, through the unpickler directly.
    for payload in (b"cbuiltins\nexec\n(Vopen('" + str(marker).encode() + b"', 'w')\ntR.",
                    b"csubprocess\ncheck_call\n((Vtouch\nV" + str(marker).encode() + b"\nltR."):
        with pytest.raises(pickle.UnpicklingError, match="not allowed"):
            safe_pickle.load(io.BytesIO(payload))
    assert not marker.exists()


def test_unusable_sample_rate_refused_before_resampling(tmp_path, monkeypatch):
    """A header damaged to 16001 Hz would make torchaudio build a 2.6e8-coefficient kernel
    (GiBs); the loader refuses it without calling the resampler."""
    assert clip_mod.resample_kernel_size(22050) < 200_000  # 22.05 kHz: small kernel
    assert clip_mod.resample_kernel_size(16001) > clip_mod.MAX_RESAMPLE_KERNEL

    def boom(*a, **k):
        raise AssertionError("resampler called")

    monkeypatch.setattr(clip_mod.audio_io, "resample_to_16k", boom)
    with pytest.raises(DataError, match="16001 Hz"):
        clip_mod.to_16k(np.zeros(100, np.float32), 16001, "x.wav")
    with pytest.raises(DataError, match="sample rate 0"):
        clip_mod.to_16k(np.zeros(100, np.float32), 0, "x.wav")
    with pytest.raises(DataError, match="x.wav"):  # 1 Hz: 2^20 samples would become 1.7e10
        clip_mod.to_16k(np.zeros(1 << 20, np.float32), 1, "x.wav")


def test_talkshow_odd_rate_wav_refused(one_clip, monkeypatch):
    """The same through the loader: a 16001 Hz WAV is a DataError naming it, and torchaudio's
    resampler is never reached."""
    root, _, wav, _, _ = one_clip
    audio.write_wav(wav, np.zeros(2 * 16001), 16001)

    def boom(*a, **k):
        raise AssertionError("resampler called")

    monkeypatch.setattr(audio, "resample_to_16k", boom)
    with pytest.raises(DataError) as ei:
        talkshow.load_dir(root)
    assert str(wav) in str(ei.value) and "16001 Hz" in str(ei.value)


def test_cli_reports_data_error_with_path(one_clip, tmp_path, capsys):
    """`python -m s2m_export train` on a damaged clip: exit 1, one line naming the file."""
    root, pkl, wav, js, raw = one_clip
    _corrupt("truncated_pkl", root, pkl, wav, js, raw)
    rc = cli.main(["train", "--talkshow", str(root), "--preset", "toy", "--encoder", "random",
                   "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 1 and f"error: {pkl}" in err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------------ BEAT2


def _beat2_poses(frames: int) -> np.ndarray:
    # column c of frame f holds c/1000 + f/1e5: every value says where it came from
    return (np.arange(165)[None, :] / 1000 + np.arange(frames)[:, None] / 1e5).astype(np.float32)


def write_beat2(root, name: str, frames: int = 45, rate=30, poses=None, wav_seconds=None,
                wav=True, compressed=False, subtype=None, wav_rate=SR, channels=1):
    """A BEAT2 take under `root`. The WAV: 16-bit PCM through `audio.write_wav` (subtype None),
    else written by soundfile with that subtype ('FLOAT': IEEE float32, format 3, as BEAT2's
    wave16k/ files are) at `wav_rate` with `channels` channels. Returns (npz, samples written:
    float32 [n] or [n, channels])."""
    (root / "smplxflame_30").mkdir(parents=True, exist_ok=True)
    (root / "wave16k").mkdir(parents=True, exist_ok=True)
    poses = _beat2_poses(frames) if poses is None else poses
    save = np.savez_compressed if compressed else np.savez
    save(root / "smplxflame_30" / f"{name}.npz", poses=poses,
         trans=np.zeros((len(poses), 3), np.float32), betas=np.zeros(300, np.float32),
         expressions=np.zeros((len(poses), 100), np.float32), model="smplx2020",
         gender="neutral", mocap_frame_rate=np.array(rate))
    x = None
    if wav:
        n = int(round((frames / FPS if wav_seconds is None else wav_seconds) * wav_rate))
        shape = (n,) if channels == 1 else (n, channels)
        x = 0.2 * np.random.default_rng(len(name)).standard_normal(shape).clip(-4, 4) / 4
        path = root / "wave16k" / f"{name}.wav"
        if subtype is None:
            audio.write_wav(path, x, wav_rate)
        else:
            import soundfile

            x = x.astype(np.float32)
            soundfile.write(str(path), x, wav_rate, subtype=subtype)
    return root / "smplxflame_30" / f"{name}.npz", x


def test_beat2_load_and_columns(tmp_path):
    root = tmp_path / "beat2"
    write_beat2(root, "2_scott_0_1_1", frames=45)
    _, x = write_beat2(root, "10_kieks_0_9_9", frames=60)
    clips = beat2.load_dir(root)
    assert [(c.speaker, c.name) for c in clips] == [("kieks", "10_kieks_0_9_9"),
                                                    ("scott", "2_scott_0_1_1")]
    c = clips[0]
    p = _beat2_poses(60)
    assert c.motion.shape == (60, 129) and c.motion.dtype == np.float32
    # exact copies: joint 3 -> poses[:, 9:12], joint 25 (left index1) -> poses[:, 75:78]
    np.testing.assert_array_equal(c.motion[:, 0:3], p[:, 9:12])
    np.testing.assert_array_equal(c.motion[:, 39:42], p[:, 75:78])
    np.testing.assert_array_equal(c.motion[:, 84:87], p[:, 120:123])  # joint 40, right index1
    for k, j in enumerate(SMPLX_JOINTS):  # every joint: poses columns 3j..3j+2
        np.testing.assert_array_equal(c.motion[:, 3 * k:3 * k + 3], p[:, 3 * j:3 * j + 3])
    assert len(c.audio) == 60 * SR // FPS
    # 16-bit WAV round trip: max abs <= 0.5/32768
    assert np.abs(c.audio - x).max() <= 0.5 / 32768 + 1e-7
    assert clips[1].frames == 45 and clips[1].source.endswith("2_scott_0_1_1.npz")


def _fmt_tag(path) -> int:
    """The WAV header's format tag (1 integer PCM, 3 IEEE float)."""
    b = path.read_bytes()
    assert b[:4] == b"RIFF" and b[8:16] == b"WAVEfmt "
    return int.from_bytes(b[20:22], "little")


def test_beat2_float_wav_as_beat2_writes_it(tmp_path):
    """BEAT2's wave16k/*.wav are 32-bit IEEE float (format 3), which the standard library's
    `wave` refuses ("unknown format: 3"). The loader reads them through soundfile; at 16 kHz
    the samples are the file's float32 values exactly (rtol = atol = 0)."""
    root = tmp_path / "beat2"
    npz, x = write_beat2(root, "2_scott_0_1_1", frames=60, subtype="FLOAT")
    wav = root / "wave16k" / "2_scott_0_1_1.wav"
    assert _fmt_tag(wav) == 3
    with pytest.raises(wave.Error, match="unknown format: 3"):
        wave.open(str(wav), "rb")  # the old decoder's failure, which this test guards
    (c,) = beat2.load_dir(root)
    assert c.audio.dtype == np.float32 and len(c.audio) == 60 * SR // FPS == len(x)
    np.testing.assert_array_equal(c.audio, x)


def test_beat2_float_wav_other_rate_and_stereo_resampled_as_rust(tmp_path):
    """A 48 kHz stereo float WAV: channels averaged in float32, then torchaudio's polyphase
    resampler with its defaults (the one the Rust side reproduces), called here directly;
    exact (rtol = atol = 0: the same float32 operations)."""
    import torchaudio.functional as taF

    root = tmp_path / "beat2"
    _, x = write_beat2(root, "2_scott_0_1_1", frames=60, subtype="FLOAT", wav_rate=48000,
                       channels=2)
    (c,) = beat2.load_dir(root)
    mono = ((x[:, 0] + x[:, 1]) / np.float32(2)).astype(np.float32)
    want = taF.resample(torch.from_numpy(mono), 48000, 16000).numpy()
    assert len(want) == 60 * SR // FPS
    np.testing.assert_array_equal(c.audio, want)


@pytest.mark.parametrize("subtype,scale", [("PCM_16", 32768.0), ("PCM_24", 8388608.0),
                                           ("PCM_32", 2147483648.0)])
def test_beat2_integer_pcm_wav_exact(tmp_path, subtype, scale):
    """Integer PCM gives exactly the floats it gave before soundfile: int / 2^(bits-1) (int16 /
    32768), rounded once to float32 (rtol = atol = 0), the same as `audio.read_wav`."""
    import soundfile

    root = tmp_path / "beat2"
    write_beat2(root, "2_scott_0_1_1", frames=60, wav=False)
    wav = root / "wave16k" / "2_scott_0_1_1.wav"
    rng = np.random.default_rng(3)
    bits = int(subtype[4:])
    ints = rng.integers(-(1 << (bits - 1)), 1 << (bits - 1), 32000, dtype=np.int64)
    ints[:2] = [-(1 << (bits - 1)), (1 << (bits - 1)) - 1]  # both extremes
    stored = ints << (32 - bits)  # soundfile takes int32 left-aligned
    soundfile.write(str(wav), stored.astype(np.int32), SR, subtype=subtype)
    assert _fmt_tag(wav) == 1
    (c,) = beat2.load_dir(root)
    want = (ints.astype(np.float64) / scale).astype(np.float32)
    np.testing.assert_array_equal(c.audio, want)
    np.testing.assert_array_equal(c.audio, audio.read_wav(wav)[0])


@pytest.mark.parametrize("kind", ["poses_shape", "rate_60", "wav_missing", "corrupt_npz",
                                  "truncated_npz", "deflate_damaged", "no_poses", "nan",
                                  "wav_length", "rate_array", "wav_nan", "wav_garbage"])
def test_beat2_errors(tmp_path, kind):
    root = tmp_path / "beat2"
    name = "2_scott_0_1_1"
    npz = root / "smplxflame_30" / f"{name}.npz"
    wav = root / "wave16k" / f"{name}.wav"
    expect = npz
    if kind == "poses_shape":
        write_beat2(root, name, poses=_beat2_poses(45)[:, :156])
    elif kind == "rate_60":
        write_beat2(root, name, rate=60)
    elif kind == "rate_array":
        write_beat2(root, name, rate=np.array([30, 30]))
    elif kind == "wav_missing":
        write_beat2(root, name, wav=False)
    elif kind == "corrupt_npz":
        write_beat2(root, name)
        npz.write_bytes(np.random.default_rng(0).bytes(3000))
    elif kind == "deflate_damaged":
        write_beat2(root, name, compressed=True)
        b = bytearray(npz.read_bytes())
        b[60] ^= 0xFF  # inside poses.npy's deflate stream: zlib.error (or a CRC error)
        npz.write_bytes(bytes(b))
    elif kind == "truncated_npz":
        write_beat2(root, name)
        npz.write_bytes(npz.read_bytes()[:2000])
    elif kind == "no_poses":
        write_beat2(root, name)
        np.savez(npz, trans=np.zeros((45, 3)), mocap_frame_rate=np.array(30))
    elif kind == "nan":
        p = _beat2_poses(45)
        p[3, 75] = np.inf  # joint 25 x -> motion column 39
        write_beat2(root, name, poses=p)
    elif kind == "wav_length":
        write_beat2(root, name, wav_seconds=45 / FPS + 0.6)
        expect = wav
    elif kind == "wav_nan":  # a float WAV can hold NaN; it must not reach the encoder
        import soundfile

        write_beat2(root, name, wav=False)
        x = np.zeros(24000, np.float32)
        x[1234] = np.nan
        soundfile.write(str(wav), x, SR, subtype="FLOAT")
        expect = wav
    elif kind == "wav_garbage":
        write_beat2(root, name, wav=False)
        wav.write_bytes(b"RIFF" + np.random.default_rng(1).bytes(400))
        expect = wav
    with pytest.raises(DataError) as ei:
        beat2.load_dir(root)
    assert str(expect) in str(ei.value), str(ei.value)
    if kind == "rate_60":
        assert "60" in str(ei.value)
    if kind == "nan":
        assert "frame 3, column 39" in str(ei.value)
    if kind == "wav_nan":
        assert "index 1234" in str(ei.value)


def test_beat2_missing_folder(tmp_path):
    with pytest.raises(DataError, match="smplxflame_30"):
        beat2.load_dir(tmp_path)


# ---------------------------------------------------------------- windows, split, statistics


def _clip(frames: int, speaker="s", name="c", value=None) -> Clip:
    rng = np.random.default_rng(frames)
    m = rng.standard_normal((frames, 129)).astype(np.float32) if value is None else \
        np.full((frames, 129), value, np.float32)
    return Clip(speaker=speaker, name=name, audio=np.zeros(frames * SR // FPS, np.float32),
                motion=m, source="mem")


def test_windows_counts_and_starts():
    clips = [_clip(100), _clip(31), _clip(32), _clip(40)]
    ws = win.windows(clips, 32, 8)
    # floor((T - L) / stride) + 1 windows per clip with T >= L: 9, 0, 1, 2
    assert [(w.clip, w.start) for w in ws] == (
        [(0, s) for s in range(0, 69, 8)] + [(2, 0)] + [(3, 0), (3, 8)])
    assert all(w.length == 32 for w in ws)
    assert len(win.windows([_clip(5)], 1, 1)) == 5
    assert len(win.windows([_clip(300)], 300, 5)) == 1 and win.windows([_clip(299)], 300, 5) == []
    for bad in ((0, 1), (1, 0)):
        with pytest.raises(ValueError):
            win.windows(clips, *bad)


def test_audio_span_matches_frames():
    c = _clip(90)
    c.audio = np.arange(len(c.audio), dtype=np.float32)
    s = c.audio_span(3, 30)  # frames 3..32 -> samples 3*16000/30 = 1600 .. 33*16000/30 = 17600
    assert s[0] == 1600 and len(s) == 16000


def test_stats_mean_std_and_floor():
    a, b = _clip(50), _clip(70)
    a.motion[:, 5] = 0.25
    b.motion[:, 5] = 0.25  # a constant joint value
    mean, std = win.stats([a, b])
    allm = np.concatenate([a.motion, b.motion]).astype(np.float64)
    assert mean.dtype == np.float32 and std.shape == (129,)
    # rtol 1e-6: float64 statistics rounded to float32
    np.testing.assert_allclose(mean, allm.mean(0), rtol=1e-6, atol=1e-7)
    keep = np.arange(129) != 5
    np.testing.assert_allclose(std[keep], allm.std(0)[keep], rtol=1e-6)
    assert std[5] == np.float32(0.01)  # floored at min_std, exactly
    assert win.stats([a, b], min_std=0.5)[1][5] == np.float32(0.5)
    with pytest.raises(ValueError):
        win.stats([])


def test_split_rules():
    clips = [_clip(180, "a", "a2"), _clip(300, "a", "a3"), _clip(300, "a", "a1"),
             _clip(300, "b", "b1"),  # one clip: train only
             _clip(90, "c", "c1"), _clip(120, "c", "c2")]  # all under 5 s: none held out
    train, val = win.split(clips)
    assert [(c.speaker, c.name) for c in val] == [("a", "a1")]  # longest; tie -> first by name
    assert sorted(c.name for c in train) == ["a2", "a3", "b1", "c1", "c2"]
    assert [c.name for c in win.split(clips, min_val_seconds=3.5)[1]] == ["a1", "c2"]


def test_normalisation_stats_include_mirrored_copies():
    """With --mirror the denoiser trains on clips + mirrored clips, so its statistics are those
    of both (float64 reference, rtol 1e-6 as above); on a left-leaning toy clip they differ
    from the unmirrored ones, left and right statistics mirror each other and the spine's y/z
    means vanish. Without --mirror: the clips' statistics, exactly."""
    a, b = _clip(50, name="a"), _clip(70, name="b")
    for c in (a, b):
        c.motion[:, 33:36] += 0.8  # left wrist (joint 20) raised; right wrist (36:39) not
        c.motion[:, 0:3] += 0.3  # spine1 leaning: y and z flip under the mirror
    on = dn.TrainConfig(mirror=True)
    mean, std = dn.normalisation_stats([a, b], on)
    both = np.concatenate([a.motion, b.motion, mirror(a.motion), mirror(b.motion)]
                          ).astype(np.float64)
    np.testing.assert_allclose(mean, both.mean(0), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(std, np.maximum(both.std(0), 0.01), rtol=1e-6)
    plain_mean, plain_std = win.stats([a, b])
    # the raised wrist: mean about 0.8 unmirrored, about 0.4 with its mirror; std widened
    assert plain_mean[33] > 0.6 and abs(mean[33] - plain_mean[33]) > 0.3
    assert np.abs(std - plain_std).max() > 0.1
    flip = np.array([1, -1, -1], np.float32)
    np.testing.assert_allclose(mean[33:36], mean[36:39] * flip, rtol=0, atol=1e-6)
    np.testing.assert_allclose(std[33:36], std[36:39], rtol=1e-6)
    assert np.abs(mean[1:3]).max() < 1e-6 and mean[0] > 0.2
    off = dn.normalisation_stats([a, b], dn.TrainConfig(mirror=False))
    np.testing.assert_array_equal(off[0], plain_mean)
    np.testing.assert_array_equal(off[1], plain_std)


def _split_csv(path, text: str):
    path.write_text(text, encoding="utf-8")
    return path


def test_read_split_csv(tmp_path):
    """BEAT2's format: header `id,type`, types train / val / test / additional; a BOM, spaces,
    blank lines and a repeated row are tolerated."""
    p = _split_csv(tmp_path / "train_test_split.csv",
                   "\ufeffid,type\n2_scott_0_1_1,train\n 2_scott_0_2_2 , val\n\n"
                   "2_scott_0_3_3,test\n2_scott_1_1_1,additional\n2_scott_0_1_1,train\n")
    assert win.read_split_csv(p) == {"2_scott_0_1_1": "train", "2_scott_0_2_2": "val",
                                     "2_scott_0_3_3": "test", "2_scott_1_1_1": "additional"}


@pytest.mark.parametrize("text,match", [
    ("name,split\n2_scott_0_1_1,train\n", "id,type"),
    ("id,type\n2_scott_0_1_1,training\n", "training"),
    ("id,type\n2_scott_0_1_1,train\n2_scott_0_1_1,test\n", "train and as test"),
    ("id,type\n,train\n", "empty id"),
    (b"id,type\n\xff\xfe,train\n", "not a CSV"),
])
def test_read_split_csv_errors(tmp_path, text, match):
    p = tmp_path / "split.csv"
    (p.write_bytes if isinstance(text, bytes) else p.write_text)(text)
    with pytest.raises(DataError, match=match) as ei:
        win.read_split_csv(p)
    assert str(p) in str(ei.value)
    with pytest.raises(DataError, match="cannot read"):
        win.read_split_csv(tmp_path / "absent.csv")


def test_split_csv_partitions_by_type():
    clips = [_clip(300, "scott", "2_scott_0_3_3"), _clip(300, "scott", "2_scott_0_1_1"),
             _clip(90, "scott", "2_scott_0_2_2"), _clip(120, "kieks", "10_kieks_0_1_1"),
             _clip(60, "scott", "2_scott_1_1_1")]
    rows = {"2_scott_0_1_1": "train", "2_scott_0_2_2": "val", "2_scott_0_3_3": "test",
            "2_scott_1_1_1": "additional", "10_kieks_0_1_1": "train",
            "10_kieks_0_9_9": "train"}  # listed, not loaded: fine
    parts = win.split_csv(clips, rows)
    names = {k: [c.name for c in v] for k, v in parts.items()}
    assert names == {"train": ["10_kieks_0_1_1", "2_scott_0_1_1"], "val": ["2_scott_0_2_2"],
                     "test": ["2_scott_0_3_3"], "additional": ["2_scott_1_1_1"]}
    # the documented split would have held out the longest scott clip instead
    assert [c.name for c in win.split(clips)[1]] == ["2_scott_0_1_1"]
    del rows["2_scott_0_2_2"]
    with pytest.raises(DataError, match="does not list 1 loaded clip.*scott/2_scott_0_2_2"):
        win.split_csv(clips, rows, "x.csv")


def test_cli_train_with_beat2_split_csv(tmp_path, capsys):
    """`train --split beat2-csv` reads <beat2>/train_test_split.csv: its train takes train
    (the model's provenance names them and its validation take), test and additional takes
    are left out; a loaded take the file does not list is an error naming the file;
    --split-csv PATH points elsewhere."""
    from s2m_export import export

    root = tmp_path / "beat2"
    for name in ("2_scott_0_1_1", "2_scott_0_2_2", "2_scott_0_3_3", "4_lawrence_0_1_1",
                 "4_lawrence_1_1_1"):
        write_beat2(root, name, frames=45)
    csv_path = _split_csv(root / "train_test_split.csv",
                          "id,type\n2_scott_0_1_1,train\n2_scott_0_2_2,val\n"
                          "2_scott_0_3_3,test\n4_lawrence_0_1_1,train\n"
                          "4_lawrence_1_1_1,additional\n")
    base = ["train", "--beat2", str(root), "--preset", "toy", "--encoder", "random",
            "--steps", "1", "--threads", "1"]
    rc = cli.main(base + ["--split", "beat2-csv", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "train: ['lawrence/4_lawrence_0_1_1', 'scott/2_scott_0_1_1']" in err
    assert "validation: ['scott/2_scott_0_2_2']" in err
    data = export.load(tmp_path / "run" / "model.safetensors").cfg.provenance.data
    assert data.startswith("2 training clips") and "validation: scott/2_scott_0_2_2" in data
    assert "split: BEAT2 train_test_split.csv" in data
    # the same data under the default split: all five clips are under 5 s, all train
    other = _split_csv(tmp_path / "other.csv", csv_path.read_text().replace(
        "2_scott_0_3_3,test\n", ""))
    rc = cli.main(base + ["--split-csv", str(other), "--out", str(tmp_path / "bad")])
    err = capsys.readouterr().err
    assert rc == 1 and f"error: {other}: does not list 1 loaded clip" in err
    assert not (tmp_path / "bad").exists()
    rc = cli.main(base + ["--split", "longest", "--split-csv", str(other), "--out",
                          str(tmp_path / "bad")])
    assert rc == 1 and "--split-csv needs --split beat2-csv" in capsys.readouterr().err


def _partner(name: str) -> str:
    if name.startswith("left_"):
        return "right_" + name[5:]
    if name.startswith("right_"):
        return "left_" + name[6:]
    return name


def test_mirror_involution_and_left_right_swap():
    x = np.random.default_rng(0).standard_normal((7, 129)).astype(np.float32)
    y = mirror(x)
    assert y.shape == x.shape and y.dtype == np.float32
    np.testing.assert_array_equal(mirror(y), x)  # involution, exactly (sign flips and a swap)
    flip = np.array([1, -1, -1], np.float32)
    # wrists: left (joint 20, columns 33:36) <-> right (joint 21, columns 36:39), y and z negated
    np.testing.assert_array_equal(y[:, 33:36], x[:, 36:39] * flip)
    np.testing.assert_array_equal(y[:, 36:39], x[:, 33:36] * flip)
    # every joint against its partner by name (spine, neck, head are their own partners)
    for i, n in enumerate(JOINT_NAMES):
        p = JOINT_NAMES.index(_partner(n))
        np.testing.assert_array_equal(y[:, 3 * i:3 * i + 3], x[:, 3 * p:3 * p + 3] * flip,
                                      err_msg=n)
    assert not np.array_equal(y, x * np.tile(flip, 43))  # the swap is not a no-op


# ----------------------------------------------------------------------------------- features


def _sine(hz: float, seconds: float = 1.0, amp: float = 1.0) -> np.ndarray:
    t = np.arange(int(seconds * SR)) / SR
    return (amp * np.sin(2 * np.pi * hz * t)).astype(np.float32)


def test_f0_of_sines_and_harmonics():
    f = features.f0(_sine(200, amp=0.5))
    assert len(f) == 1 + (SR - 400) // 160
    # every frame voiced and within 3% of 200 Hz (integer-lag resolution is 1.25% here)
    assert np.all(np.abs(f / 200 - 1) < 0.03), (f.min(), f.max())
    for hz in (80, 120, 333):  # harmonic-rich tones: no octave errors (within 3%)
        t = np.arange(SR) / SR
        x = (0.2 * sum(np.sin(2 * np.pi * hz * k * t) / k for k in range(1, 8))).astype(np.float32)
        f = features.f0(x)
        assert np.all(np.abs(f / hz - 1) < 0.03), (hz, f.min(), f.max())


def test_f0_silence_and_noise_unvoiced():
    assert not features.f0(np.zeros(SR, np.float32)).any()  # silence: F0 = 0 in every frame
    noise = 0.1 * np.random.default_rng(0).standard_normal(SR).astype(np.float32)
    assert (features.f0(noise) > 0).mean() < 0.1  # white noise: under 10% of frames voiced
    assert len(features.f0(np.zeros(399, np.float32))) == 0


def test_energy_db():
    e = features.energy_db(_sine(200))
    # full-scale sine: RMS 1/sqrt(2) = -3.01 dB; +-0.05 dB (a 400-sample frame is 5 periods)
    assert np.all(np.abs(e + 3.0103) < 0.05), (e.min(), e.max())
    assert np.all(np.abs(features.energy_db(_sine(200, amp=0.01)) + 43.01) < 0.05)  # -40 dB
    assert features.energy_db(np.zeros(SR, np.float32)).max() < -100  # silence: the 1e-12 floor
    s = features.summary(features.energy_db(_sine(200)), features.f0(_sine(200)))
    assert len(s) == len(features.SUMMARY_NAMES)
    # log F0 mean within 3% of 200 Hz, all voiced, no pauses
    assert abs(np.exp(s[0]) / 200 - 1) < 0.03 and s[2] == 1.0 and s[5] == 0.0


# ------------------------------------------------------------------------------------- espeak


def _utt(**kw) -> espeak.Utterance:
    u = espeak.Utterance(text="Honestly, the people in this city really want a wonderful story "
                              "about music and science today.",
                         lang="en-us", variant="m1", rate=160, pitch=50, amplitude=100, gap=0)
    return dataclasses.replace(u, **kw)


def test_espeak_synthesize():
    need_espeak()
    a = espeak.synthesize(_utt())
    assert a.dtype == np.float32 and a.ndim == 1
    # 16 kHz: 13 words at 160 wpm last several seconds, far from a 22.05 kHz sample count
    assert 2.0 < len(a) / SR < 10.0
    assert float(np.abs(a).max()) > 0.05 and float(np.abs(a).max()) <= 1.0
    slow, fast = espeak.synthesize(_utt(rate=100)), espeak.synthesize(_utt(rate=300))
    assert len(fast) < 0.6 * len(slow)  # 3x the rate: well under 0.6x the length
    # higher espeak pitch -> higher median F0 of the voiced frames (at least 15% higher)
    lo = features.f0(espeak.synthesize(_utt(pitch=10)))
    hi = features.f0(espeak.synthesize(_utt(pitch=90)))
    assert np.median(hi[hi > 0]) > 1.15 * np.median(lo[lo > 0])


def test_espeak_corpus_is_seeded():
    need_espeak()
    a = espeak.corpus(2, seed=3)
    b = espeak.corpus(2, seed=3)
    assert [u for u, _ in a] == [u for u, _ in b]
    for (_, x), (_, y) in zip(a, b):
        np.testing.assert_array_equal(x, y)  # deterministic synthesis, bit for bit
    assert [u for u, _ in espeak.corpus(1, seed=4)] != [a[0][0]]


def test_matched_utterance_maps_quantiles_to_settings():
    """Quantile 0 gives the bottom of each espeak setting range, 1 the top (jitter 0); pace
    raises the rate and shortens the word gaps; the evaluation's voices are never drawn; the
    text fills the span at that rate."""
    rng = np.random.default_rng(0)
    lo = espeak.matched_utterance(rng, 0.0, 0.0, 0.0, 4.0, jitter=0.0)
    hi = espeak.matched_utterance(rng, 1.0, 1.0, 1.0, 4.0, jitter=0.0)
    assert (lo.pitch, lo.amplitude, lo.rate, lo.gap) == (espeak.PITCH[0], espeak.AMPLITUDE[0],
                                                         espeak.RATE[0], espeak.GAP_MAX)
    assert (hi.pitch, hi.amplitude, hi.rate, hi.gap) == (espeak.PITCH[1], espeak.AMPLITUDE[1],
                                                         espeak.RATE[1], 0)
    # linear in between (values chosen to land on whole numbers: no rounding ties)
    mid = espeak.matched_utterance(rng, 0.5, 0.2, 0.75, 4.0, jitter=0.0)
    assert (mid.pitch, mid.amplitude, mid.rate, mid.gap) == (50, 64, 225, 2)
    # 4 s at 270 wpm is 18 words; the text has 1.3x that plus 2
    assert len(hi.text.split()) == int(np.ceil(1.3 * 4.0 * 270 / 60)) + 2
    draws = [espeak.matched_utterance(rng, 0.5, 0.5, 0.5, 2.0) for _ in range(400)]
    assert not {u.voice for u in draws} & set(espeak.EVAL_VOICES)
    assert len({u.voice for u in draws}) > 50  # 125 voices to draw from
    # jitter 0.1 keeps a quantile within 0.1 of where it was: pitch 50 +- 9
    assert all(41 <= u.pitch <= 59 for u in draws)


def test_espeak_missing_is_a_data_error(monkeypatch):
    monkeypatch.setattr(espeak.shutil, "which", lambda name: None)
    with pytest.raises(DataError, match="espeak-ng"):
        espeak.synthesize(_utt())

