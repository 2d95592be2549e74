"""Quest take -> 43-joint dirvecs: known motion recovered, gaps, exclusions, mirroring, audio."""

import argparse
import json

import numpy as np
import pytest

from cospeech import skeleton
from cospeech.capture.convert import convert_session, take_clips
from cospeech.capture.folder import load_session
from cospeech.capture.session import SessionError
from cospeech.capture.synthetic import write_synthetic_session, xr_frames
from cospeech.data.corpus import Corpus
from cospeech.data.sources import quest
from cospeech.errors import UserError

from browser.quest_helpers import ARM_BONES, FINGER_BONES, bone_errors, known_motion, speechy_audio


@pytest.fixture(scope="module")
def truth():
    dv = known_motion(300, seed=3)  # 20 s at 15 Hz
    return dv, skeleton.dirvec_to_positions(dv)


def make(tmp_path, P, *, body=True, audio_t0_s=0.0, seconds=None, excluded=(), **kw):
    frames = xr_frames(P, **{"body": body, "rate": 30.0, **kw})
    seconds = seconds or len(P) / 15
    return write_synthetic_session(tmp_path, frames, speechy_audio(seconds), body=body,
                                   audio_t0_s=audio_t0_s, excluded=excluded)


@pytest.mark.parametrize("heading", [30.0, -135.0])
def test_body_tracked_take_recovers_arms_and_fingers(tmp_path, truth, heading):
    dv, P = truth
    take = convert_session(make(tmp_path, P, heading_deg=heading, origin=(-1.0, 1.1, 2.0)))
    assert take.body_tracking and take.valid.all() and not take.estimated.any()
    assert take.dirvec.shape == (len(dv), 126) and take.dirvec.dtype == np.float32
    err = bone_errors(take.dirvec, dv)
    assert err[:, ARM_BONES].max() < 1.5, err[:, ARM_BONES].max()
    assert err[:, FINGER_BONES].max() < 1.5
    skeleton.check_ted_frame(take.dirvec)
    (clip_dv, audio, meta), = take_clips(take)
    assert len(audio) == round(len(clip_dv) / 15 * 16000)
    assert meta["body_tracking"] and meta["estimated_joints"] == [] and meta["session"] == take.session_id


def test_without_body_tracking_shoulders_and_elbows_are_estimated(tmp_path, truth):
    dv, P = truth
    take = convert_session(make(tmp_path, P, body=False))
    assert not take.body_tracking and take.estimated.all()
    err = bone_errors(take.dirvec, dv)
    assert err[:, FINGER_BONES].mean() < 4
    assert np.median(err[:, ARM_BONES]) < 25, np.median(err[:, ARM_BONES], 0)
    meta = take.clip_meta(0, len(dv))
    assert set(meta["estimated_joints"]) == {"neck", "spine", "left_shoulder", "right_shoulder",
                                              "left_elbow", "right_elbow"}
    assert meta["estimated_fraction"] == 1.0 and "nose" in meta["synthesised_joints"]
    skeleton.check_ted_frame(take.dirvec)


def test_irregular_timestamps_are_resampled_by_time(tmp_path, truth):
    dv, P = truth
    frames = xr_frames(P[:150], rate=90)
    rng = np.random.default_rng(0)
    keep = [f for f in frames if rng.random() > 0.15]  # dropped XR frames
    for f in keep[1:-1]:
        f["t"] = round(f["t"] + rng.uniform(0, 0.004), 6)
    path = write_synthetic_session(tmp_path, keep, speechy_audio(10))
    take = convert_session(path)
    err = bone_errors(take.dirvec, dv[:len(take.dirvec)])
    assert err[:, ARM_BONES].max() < 3 and take.valid.all()


def test_short_gaps_filled_long_gaps_flagged_and_split(tmp_path, truth):
    dv, P = truth
    path = make(tmp_path, P, drop=[(5.0, 5.2, "left"), (11.0, 13.0, "right")])
    take = convert_session(path)
    assert [g["stream"] for g in take.filled_gaps] == ["left"]
    assert [g["stream"] for g in take.long_gaps] == ["right"]
    g = take.long_gaps[0]
    assert 10.9 < g["start_s"] < 11.2 and 12.9 < g["end_s"] < 13.2
    assert take.valid[int(5.1 * 15)] and not take.valid[int(12 * 15)]
    segs = take.segments(34)
    assert len(segs) == 2 and segs[0][0] == 0 and segs[1][1] == len(dv)
    err = bone_errors(take.dirvec, dv)
    assert err[int(5.0 * 15):int(5.2 * 15) + 1, ARM_BONES].max() < 5  # interpolated across


def test_excluded_intervals_are_honoured(tmp_path, truth):
    dv, P = truth
    take = convert_session(make(tmp_path, P, excluded=[(0.0, 3.0), (10.0, 12.0)]))
    segs = take.segments()
    assert segs == [(45, 150), (180, 300)]
    metas = [m for _, _, m in take_clips(take)]
    assert [m["start_s"] for m in metas] == [3.0, 12.0] and metas[0]["excluded"] == [[0.0, 3.0], [10.0, 12.0]]


@pytest.mark.parametrize("body", [True, False])
@pytest.mark.parametrize("how", ["swap_sides", "mirror"])
def test_mirrored_input_is_detected(tmp_path, truth, body, how):
    _, P = truth
    with pytest.raises(UserError, match="mirrored"):
        convert_session(make(tmp_path, P, body=body, **{how: True}))


def test_audio_is_aligned_by_the_clock(tmp_path, truth):
    _, P = truth
    sr = 48000
    audio = np.zeros(int(21 * sr), dtype=np.float32)
    click_t = 6.0  # take time of a click
    t0 = -0.5  # audio started 0.5 s before the take epoch
    audio[int((click_t - t0) * sr):int((click_t - t0) * sr) + 480] = 0.9
    path = write_synthetic_session(tmp_path, xr_frames(P, rate=30), audio, audio_t0_s=t0)
    take = convert_session(path)
    a = take.audio_for(0, len(take.dirvec))
    assert len(a) == round(len(take.dirvec) / 15 * 16000)
    assert abs(np.argmax(np.abs(a)) / 16000 + take.t0 - click_t) < 0.005


def test_tampered_sessions_fail_clearly(tmp_path, truth):
    _, P = truth
    path = make(tmp_path, P[:60])
    meta = json.loads((path / "meta.json").read_text())
    (path / "meta.json").write_text(json.dumps({**meta, "schema_version": 99}))
    with pytest.raises(SessionError, match="schema_version"):
        load_session(path)
    (path / "meta.json").write_text(json.dumps(meta))
    lines = (path / "motion.jsonl").read_text().splitlines()
    (path / "motion.jsonl").write_text("\n".join(lines[:5] + [lines[3]] + lines[5:]) + "\n")
    with pytest.raises(SessionError, match="does not increase"):
        load_session(path)


def test_prepare_quest_corpus_resumable_and_reports_failures(tmp_path, truth, capsys):
    _, P = truth
    takes = tmp_path / "takes"
    a = make(takes, P[:150])
    b = make(takes, P, excluded=[(9.0, 10.0)])
    bad = make(takes, P[:100])
    (bad / "motion.jsonl").write_text("{broken\n")
    out = tmp_path / "corpus"
    rep = quest.prepare_quest([takes], out, speaker="p1", workers=1, progress=False)
    assert rep.found == 3 and rep.converted == 2 and rep.clips == 3 and len(rep.failed) == 1
    assert rep.failed[0][0] == bad.name and "malformed JSON" in rep.failed[0][1]
    c = Corpus(out)
    assert len(c) == 3 and c.speakers() == ["p1"]
    for clip in c.clips():
        assert clip.domain == "quest" and clip.split == "test" and clip.fps == 15
        assert abs(clip.n_samples / 16000 - clip.n_frames / 15) < 0.1
        skeleton.check_ted_frame(np.asarray(clip.dirvec))
    assert {e["meta"]["session"] for e in c.entries} == {a.name, b.name}
    assert {e["meta"]["source_key"] for e in c.entries} == {a.name, b.name}
    rep2 = quest.prepare_quest([a, b], out, workers=1, progress=False)
    assert rep2.converted == 0 and rep2.skipped_done == 2
    parser = argparse.ArgumentParser()
    quest.register(parser.add_subparsers())
    args = parser.parse_args(["quest", str(bad), "--out", str(tmp_path / "c2"), "--no-progress"])
    assert args.func(args) == 1
    assert "1 failed" in capsys.readouterr().out and not (tmp_path / "c2" / "corpus.json").exists()
    args = parser.parse_args(["quest", str(a), "--out", str(tmp_path / "c3"), "--no-progress",
                              "--workers", "2", "--split", "enroll"])
    assert args.func(args) == 0
    (clip,) = Corpus(tmp_path / "c3").clips()
    assert clip.split == "enroll" and clip.speaker == "synthetic"


def test_a_hand_never_tracked_gives_finite_invalid_frames(tmp_path, truth, capsys):
    _, P = truth
    path = make(tmp_path / "t", P[:90], drop=[(0.0, 99.0, "left")])
    take = convert_session(path)
    assert np.all(np.isfinite(take.dirvec)) and not take.valid.any() and take.long_gaps[0]["stream"] == "left"
    rep = quest.prepare_quest([path], tmp_path / "c", workers=1, progress=False)
    assert rep.clips == 0 and "no valid stretch" in rep.failed[0][1]
