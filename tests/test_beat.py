"""BEAT adapter: real-format takes built from known motion are recovered."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cospeech import cli
from cospeech.audio import save_wav
from cospeech.data.corpus import Corpus
from cospeech.data.bvh.to_ted import FACE_JOINTS
from cospeech.data.sources import beat
from cospeech.errors import UserError
from test_sources_make import (ARM_BONES, FACE_BONES, angle_deg, beat_skeleton, ik_bvh_text, ik_dirvec,
                               mirror_text_x, swap_names_text, world_motion)

FPS_IN = 120
SECONDS = 4.0


@pytest.fixture(scope="module")
def motion():
    return world_motion(int(SECONDS * FPS_IN), FPS_IN, seed=7)


@pytest.fixture(scope="module")
def skel():
    return beat_skeleton()


def write_take(folder, stem, text, seconds=SECONDS, sr=16000):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{stem}.bvh").write_text(text)
    t = np.arange(int(seconds * sr)) / sr
    save_wav(folder / f"{stem}.wav", 0.2 * np.sin(2 * np.pi * 180 * t) * (t % 1 < 0.6), sr)


def recovered(corpus_dir, clip_id):
    return Corpus(corpus_dir).clip(clip_id)


def test_take_recovers_the_known_motion(tmp_path, motion, skel):
    write_take(tmp_path / "beat" / "2", "2_scott_0_1_1", ik_bvh_text(motion, skel, fps=FPS_IN))
    (tmp_path / "beat" / "2" / "2_scott_0_1_1.TextGrid").write_text(
        'File type = "ooTextFile"\nObject class = "TextGrid"\n\nxmin = 0\nxmax = 4\ntiers? <exists>\n'
        'size = 1\nitem []:\n    item [1]:\n        class = "IntervalTier"\n        name = "words"\n'
        '        xmin = 0\n        xmax = 4\n        intervals: size = 3\n        intervals [1]:\n'
        '            xmin = 0\n            xmax = 0.5\n            text = ""\n        intervals [2]:\n'
        '            xmin = 0.5\n            xmax = 0.9\n            text = "hello"\n'
        '        intervals [3]:\n            xmin = 0.9\n            xmax = 1.4\n            text = "there"\n')
    report = beat.prepare_beat(tmp_path / "beat", tmp_path / "c", workers=1, progress=False)
    assert report.ok and report.converted == 1, report.summary()
    clip = recovered(tmp_path / "c", "beat:2/2_scott_0_1_1")
    got, want = np.asarray(clip.dirvec), motion[::8][:clip.n_frames]
    assert clip.n_frames == 60 and clip.n_samples == 64000 and clip.fps == 15
    # arm vectors (and spine, shoulders) within 2 degrees of the known motion
    assert angle_deg(got, want)[:, ARM_BONES].max() < 2.0
    # face (synthesised from Head/HeadEnd) within 2 degrees as well
    assert angle_deg(got, want)[:, FACE_BONES].max() < 2.0
    # every bone within 2 degrees of what the BVH skeleton itself holds (finger bases incl.)
    assert angle_deg(got, ik_dirvec(motion, skel)[::8][:clip.n_frames]).max() < 2.0
    assert clip.speaker == "beat02-scott" and clip.domain == "mocap" and clip.split == "prior"
    m = clip.meta
    assert m["synthesised_joints"] == list(FACE_JOINTS) and m["language"] == "english"
    assert m["axes"] == {"left": "+X", "up": "+Y", "forward": "+Z"} and not m["mirrored_input"]
    assert m["source"] == "beat" and m["source_key"] == "2/2_scott_0_1_1"
    assert [w for w, _, _ in clip.words] == ["hello", "there"]


def test_known_quirks_and_length_mismatch(tmp_path, motion, skel):
    # Frames: count far beyond the data, a stray ".0" line, audio 1.5 s longer at 48 kHz
    text = ik_bvh_text(motion, skel, fps=FPS_IN, declared_frames=10 ** 7, trailing=".0\n")
    write_take(tmp_path / "b", "4_lawrence_0_2_2", text, seconds=SECONDS + 1.5, sr=48000)
    # and a take whose audio is 0.3 s short: trimmed without a warning
    write_take(tmp_path / "b", "4_lawrence_0_3_3", ik_bvh_text(motion, skel, fps=FPS_IN),
               seconds=SECONDS - 0.3)
    report = beat.prepare_beat(tmp_path / "b", tmp_path / "c", workers=1, progress=False)
    assert report.ok, report.summary()
    c = Corpus(tmp_path / "c")
    a, b = c.clip("beat:4_lawrence_0_2_2"), c.clip("beat:4_lawrence_0_3_3")
    warned = " ".join(a.meta["warnings"])
    assert "Frames" in warned and "trailing" in warned and "trimmed" in warned
    assert a.n_frames == 60 and abs(a.n_samples - 64000) <= 1 and a.meta["length_mismatch_s"] == 1.5
    assert "warnings" not in b.meta and b.n_frames == 55 and b.n_samples == round(55 / 15 * 16000)
    assert angle_deg(a.dirvec, motion[::8][:60])[:, ARM_BONES].max() < 2.0


@pytest.mark.parametrize("turn, axes", [
    (np.diag([-1.0, 1.0, -1.0]), {"left": "-X", "up": "+Y", "forward": "-Z"}),   # faces -Z
    (np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), {"left": "+X", "up": "+Z", "forward": "-Y"}),  # Z-up
])
def test_axis_convention_is_measured_not_assumed(tmp_path, motion, skel, turn, axes):
    write_take(tmp_path / "b", "6_carla_1_1_1", ik_bvh_text(motion, skel, fps=FPS_IN, turn=turn))
    assert beat.prepare_beat(tmp_path / "b", tmp_path / "c", workers=1, progress=False).ok
    clip = recovered(tmp_path / "c", "beat:6_carla_1_1_1")
    assert clip.meta["axes"] == axes and clip.meta["orientation"] == "axis-aligned"
    assert angle_deg(clip.dirvec, motion[::8][:clip.n_frames])[:, ARM_BONES].max() < 2.0


def test_mirrored_takes_are_detected_and_can_be_fixed(tmp_path, motion, skel):
    good = ik_bvh_text(motion, skel, fps=FPS_IN)
    write_take(tmp_path / "b", "8_catherine_0_1_1", mirror_text_x(good))     # left-handed axes
    write_take(tmp_path / "b", "8_catherine_0_2_2", swap_names_text(good))   # Left/Right names swapped
    report = beat.prepare_beat(tmp_path / "b", tmp_path / "c", workers=1, progress=False)
    assert report.converted == 0 and len(report.failed) == 2
    assert all("mirrored input" in reason for _, reason in report.failed)
    assert "mirrored input" in report.summary()
    want = motion[::8][:60]
    for policy, stem in (("reflect", "8_catherine_0_1_1"), ("swap", "8_catherine_0_2_2")):
        out = tmp_path / f"c-{policy}"
        r = beat.prepare_beat(tmp_path / "b", out, workers=1, progress=False, mirrored=policy)
        clip = recovered(out, f"beat:{stem}")
        assert clip.meta["mirrored_input"] and clip.meta["mirror_fix"] == policy
        assert angle_deg(clip.dirvec, want)[:, ARM_BONES].max() < 2.0, (policy, r.summary())


def test_speaker_and_language_filters_and_names(tmp_path, motion, skel):
    text = ik_bvh_text(motion[:120], skel, fps=FPS_IN)
    for stem in ("1_wayne_0_1_1", "2_scott_1_2_2", "12_zhao_2_1_1", "12_zhao_0_1_1"):
        write_take(tmp_path / "b", stem, text, seconds=1.0)
    (tmp_path / "b" / "notes.bvh").write_text(text)
    units, filtered = beat.discover(tmp_path / "b", speakers="2,12", lang="english")
    assert sorted(u.key for u in units) == ["12_zhao_0_1_1", "2_scott_1_2_2", "notes"] and filtered == 2
    report = beat.prepare_beat(tmp_path / "b", tmp_path / "c", speakers=[12], workers=1, progress=False)
    assert report.converted == 2 and report.failed == [("notes", "'notes' is not a BEAT take name "
                                                                  "(<id>_<name>_<type>_<a>_<b>)")]
    assert Corpus(tmp_path / "c").speakers() == ["beat12-zhao"]
    assert {e["meta"]["language"] for e in Corpus(tmp_path / "c").entries} == {"chinese", "english"}
    assert beat.parse_name("30_katya_7_3_4")["language"] == "japanese"
    for bad in ("2_scott_9_1_1", "scott_0_1_1"):
        with pytest.raises(UserError):
            beat.parse_name(bad)
    with pytest.raises(UserError, match="speaker ids"):
        beat.parse_speakers("two")
    with pytest.raises(UserError, match="--lang"):
        beat.discover(tmp_path / "b", lang="klingon")


def test_cli_parallel_resumable_with_report(tmp_path, motion, skel, capsys):
    text = ik_bvh_text(motion[:240], skel, fps=FPS_IN)
    for k in range(1, 5):
        write_take(tmp_path / "b", f"2_scott_0_{k}_{k}", text, seconds=2.0)
    (tmp_path / "b" / "2_scott_0_9_9.bvh").write_text(text)  # no wav
    args = ["data", "prepare", "beat", str(tmp_path / "b"), "--out", str(tmp_path / "c"),
            "--workers", "2", "--report", str(tmp_path / "r.json")]
    assert cli.main(args) == 1  # one item failed
    out = capsys.readouterr()
    assert "4 converted" in out.out and "2_scott_0_9_9: no 2_scott_0_9_9.wav" in out.out
    assert "prepare beat" in out.err  # the progress bar
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["converted"] == 4 and rep["failed"][0]["item"] == "2_scott_0_9_9"
    ids = [e["id"] for e in Corpus(tmp_path / "c").entries]
    assert ids == [f"beat:2_scott_0_{k}_{k}" for k in range(1, 5)]  # submission order
    write_take(tmp_path / "b", "2_scott_0_9_9", text, seconds=2.0)
    assert cli.main(args[:-2] + ["--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "4 already in the corpus (skipped)" in out and "1 converted" in out
    assert len(Corpus(tmp_path / "c")) == 5
