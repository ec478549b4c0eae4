import os
import shutil
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "tests" / "fixtures"
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
torch.set_num_threads(1)

# Real speech + motion clips beside the repository (../shared/data, see its README); every
# developer machine and CI has them, a user's fresh clone does not.
# S2M_SHARED_DATA points elsewhere (a folder holding talkshow-clips/).
SHARED_DATA = Path(os.environ.get("S2M_SHARED_DATA") or ROOT.parent / "shared" / "data")
TALKSHOW_CLIPS = SHARED_DATA / "talkshow-clips"


def need(ok: bool, reason: str, env: str = "S2M_REQUIRE_DATA") -> None:
    """Skip with `reason` when `ok` is false - or fail, when `env`=1 (scripts/test.sh sets
    S2M_REQUIRE_DATA and S2M_REQUIRE_CLI, so CI never skips these silently)."""
    if ok:
        return
    if os.environ.get(env) == "1":
        pytest.fail(f"{reason} ({env}=1 makes this a failure)")
    pytest.skip(reason)


def need_talkshow() -> Path:
    need((TALKSHOW_CLIPS / "hand_component.json").is_file(),
         f"real TalkSHOW clips not found at {TALKSHOW_CLIPS}")
    return TALKSHOW_CLIPS


def need_espeak() -> str:
    exe = shutil.which("espeak-ng")
    need(exe is not None, "espeak-ng not installed (Debian package `espeak-ng`)")
    return exe
