"""Trinity / GENEA 2020 adapter: ZXY, 60 fps BVH + 48 kHz wav in the GENEA layout."""

from __future__ import annotations

import json

import numpy as np

from cospeech import cli
from cospeech.audio import save_wav
from cospeech.data.corpus import Corpus
from cospeech.data.bvh.to_ted import TRINITY_MAP
from cospeech.data.sources import trinity
from test_sources_make import (ARM_BONES, FACE_BONES, angle_deg, ik_bvh_text, ik_dirvec, swap_names_text,
                               trinity_skeleton, world_motion)


def genea_folder(root, motion, names, *, text_fn=lambda t: t):
    skel = trinity_skeleton()
    for name in names:
        (root / "Motion").mkdir(parents=True, exist_ok=True)
        (root / "Audio").mkdir(parents=True, exist_ok=True)
        text = ik_bvh_text(motion, skel, fps=60, order="ZXY", mapping=TRINITY_MAP.joints)
        (root / "Motion" / f"{name}.bvh").write_text(text_fn(text))
        t = np.arange(int(len(motion) / 60 * 48000)) / 48000
        save_wav(root / "Audio" / f"{name}.wav", 0.3 * np.sin(2 * np.pi * 220 * t), 48000)
    return skel


def test_take_recovers_the_known_motion(tmp_path):
    motion = world_motion(300, 60, seed=5)  # 5 s at 60 fps
    skel = genea_folder(tmp_path / "genea", motion, ["Recording_001"])
    (tmp_path / "genea" / "Transcripts").mkdir()
    (tmp_path / "genea" / "Transcripts" / "Recording_001.json").write_text(json.dumps(
        [{"alternatives": [{"transcript": "so I think", "words": [
            {"start_time": "0.100s", "end_time": "0.300s", "word": "so"},
            {"start_time": "0.300s", "end_time": "0.400s", "word": "I"},
            {"start_time": "9s", "end_time": "9.5s", "word": "beyond"}]}]}]))
    header = (tmp_path / "genea" / "Motion" / "Recording_001.bvh").read_text().split("MOTION")[0]
    assert "CHANNELS 3 Zrotation Xrotation Yrotation" in header and "JOINT pCube4" in header
    report = trinity.prepare_trinity(tmp_path / "genea", tmp_path / "c", workers=1, progress=False)
    assert report.ok, report.summary()
    clip = Corpus(tmp_path / "c").clip("trinity:Motion/Recording_001")
    want = motion[::4][:clip.n_frames]
    assert clip.n_frames == 75 and clip.n_samples == 80000
    assert angle_deg(clip.dirvec, want)[:, ARM_BONES].max() < 2.0
    assert angle_deg(clip.dirvec, want)[:, FACE_BONES].max() < 2.0
    assert angle_deg(clip.dirvec, ik_dirvec(motion, skel, TRINITY_MAP.joints)[::4][:75]).max() < 2.0
    assert clip.speaker == "trinity" and clip.split == "test" and clip.meta["skeleton"] == "trinity"
    assert clip.meta["source_fps"] == 60.0
    assert [w for w, _, _ in clip.words] == ["so", "I"]
    # 48 kHz audio resampled: a 220 Hz tone keeps its pitch at 16 kHz
    spec = np.abs(np.fft.rfft(clip.audio))
    assert abs(np.argmax(spec) * 16000 / len(clip.audio) - 220) < 2


def test_cli_failures_and_mirroring(tmp_path, capsys):
    motion = world_motion(120, 60, seed=6)
    genea_folder(tmp_path / "g", motion, ["Recording_002", "Recording_003"], text_fn=swap_names_text)
    (tmp_path / "g" / "Audio" / "Recording_003.wav").unlink()
    out = str(tmp_path / "c")
    assert cli.main(["data", "prepare", "trinity", str(tmp_path / "g"), "--out", out, "--no-progress"]) == 1
    text = capsys.readouterr().out
    assert "Recording_002: mirrored input" in text and "no Recording_003.wav" in text
    assert cli.main(["data", "prepare", "trinity", str(tmp_path / "g"), "--out", out, "--no-progress",
                     "--mirrored", "swap", "--speaker", "actor1", "--split", "prior"]) == 1
    clip = Corpus(out).clip("trinity:Motion/Recording_002")
    assert clip.speaker == "actor1" and clip.split == "prior" and clip.meta["mirror_fix"] == "swap"
    assert angle_deg(clip.dirvec, motion[::4][:clip.n_frames])[:, ARM_BONES].max() < 2.0
