"""Enrollment from any recording (cospeech.data.recording, cospeech.enrollment) and `cospeech enroll`."""

import numpy as np
import pytest

from cospeech import checkpoint
from cospeech.data.bvh import write_bvh
from cospeech.data import CorpusWriter
from cospeech.errors import UserError
from cospeech.io import save_motion
from cospeech.enrollment import enroll, enrollment_start
from cospeech.data.recording import load_recording
from cospeech.style import load_style
from cospeech.timebase import resample_motion
from conftest import smooth_dirvec
from test_style import cli, make_run


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    make_run(root, seed=0)
    return root


@pytest.fixture(scope="module")
def model(run):
    return checkpoint.load(run)


def angles(a, b):
    """Per-bone angle (degrees) between two (T, 126) dirvec tracks."""
    a, b = a.reshape(len(a), -1, 3), b.reshape(len(b), -1, 3)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1, 1)))


def test_motion_npz_at_15_hz_and_resampled(tmp_path):
    dv = smooth_dirvec(200)
    save_motion(tmp_path / "a.npz", dv)
    r = load_recording(tmp_path / "a.npz")
    assert r.kind == "motion" and np.array_equal(r.dirvec, dv) and r.valid.all() and r.speaker is None
    save_motion(tmp_path / "b.npz", smooth_dirvec(400, seed=1), fps=30)
    r = load_recording(tmp_path / "b.npz")
    assert r.fps_in == 30 and r.n_frames == 200
    np.testing.assert_allclose(r.dirvec, resample_motion(smooth_dirvec(400, seed=1), 30, 15), atol=1e-6)


def test_corpus_clip(tmp_path):
    dv = smooth_dirvec(160, seed=2)
    with CorpusWriter(tmp_path / "corp") as w:
        cid = w.add(speaker="spk7", domain="mocap", split="test", dirvec=dv,
                    audio=np.zeros(160 * 16000 // 15, np.float32), id="spk7:take/1")
    r = load_recording(f"{tmp_path / 'corp'}::{cid}")
    assert r.kind == "corpus" and r.speaker == "spk7" and np.array_equal(r.dirvec, dv)
    assert r.meta["clip"] == "spk7:take/1"
    with pytest.raises(UserError, match="no clip 'nope'"):
        load_recording(f"{tmp_path / 'corp'}::nope")
    with pytest.raises(UserError, match="not a corpus"):
        load_recording(f"{tmp_path / 'missing'}::x")
    with pytest.raises(UserError, match="::CLIP_ID"):
        load_recording(tmp_path / "corp")


def test_our_bvh_export_round_trips(tmp_path):
    dv = smooth_dirvec(150, seed=3)
    write_bvh(tmp_path / "a.bvh", dv)
    r = load_recording(tmp_path / "a.bvh")
    assert r.kind == "bvh" and r.meta["skeleton"] == "cospeech" and r.dirvec.shape == dv.shape
    np.testing.assert_allclose(r.dirvec, dv, atol=1e-4)  # exact up to the file's 6 decimals
    write_bvh(tmp_path / "b.bvh", smooth_dirvec(300, seed=3), fps=30)
    assert load_recording(tmp_path / "b.bvh").n_frames == 150


def test_beat_and_trinity_bvh(tmp_path):
    from test_sources_make import beat_skeleton, ik_bvh_text, trinity_skeleton, world_motion

    dv = world_motion(300, 30.0, seed=1)
    ref = resample_motion(dv, 30.0, 15.0)
    (tmp_path / "beat.bvh").write_text(ik_bvh_text(dv, beat_skeleton(), fps=30))
    (tmp_path / "trinity.bvh").write_text(ik_bvh_text(dv, trinity_skeleton(), fps=30, order="ZXY"))
    for name in ("beat", "trinity"):
        r = load_recording(tmp_path / f"{name}.bvh")
        assert r.meta["skeleton"] == name and r.n_frames == 150 and r.fps_in == 30
        assert np.median(angles(r.dirvec, ref)) < 0.5  # face joints are synthesised; the rest is exact


def test_quest_session_uses_valid_frames_only(tmp_path):
    from cospeech.capture.synthetic import write_synthetic_session, xr_frames
    from cospeech.skeleton import dirvec_to_positions
    from test_sources_make import world_motion

    dv = world_motion(170, 15.0, seed=2)
    frames = xr_frames(dirvec_to_positions(dv), 15.0, rate=30.0)
    sd = write_synthetic_session(tmp_path / "caps", frames, np.zeros(int(11.5 * 48000), np.float32),
                                 speaker="quinn", excluded=[(1.0, 1.5)])
    r = load_recording(sd)
    assert r.kind == "quest" and r.speaker == "quinn" and not r.valid[15:22].any()
    start = enrollment_start(r)
    assert start >= 22 and r.valid[start:start + 144].all()
    with pytest.raises(UserError, match="excluded or untracked"):
        enrollment_start(r, 0.5)


def test_enrollment_span_rules():
    from cospeech.data.recording import Recording
    r = Recording(smooth_dirvec(150), "motion", "x.npz")
    assert enrollment_start(r) == 0 and enrollment_start(r, 0.4) == 6
    with pytest.raises(UserError, match=r"144 frames \(9\.6 s at 15 Hz\) from 1 s, but x.npz has 135"):
        enrollment_start(r, 1.0)
    with pytest.raises(UserError, match="non-negative"):
        enrollment_start(r, -1.0)
    with pytest.raises(UserError, match="has 100"):
        enrollment_start(Recording(smooth_dirvec(100), "motion", "y.npz"))


def test_unknown_recordings_are_clear_errors(tmp_path):
    with pytest.raises(UserError, match="no such recording"):
        load_recording(tmp_path / "nope.npz")
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(UserError, match="unknown recording type"):
        load_recording(tmp_path / "x.txt")
    (tmp_path / "d").mkdir()
    with pytest.raises(UserError, match="not a Quest session"):
        load_recording(tmp_path / "d")
    (tmp_path / "other.bvh").write_text("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation "
                                        "Yrotation\nEnd Site\n{\nOFFSET 0 1 0\n}\n}\nMOTION\nFrames: 2\n"
                                        "Frame Time: 0.0333333\n0 0 0\n0 0 0\n")
    with pytest.raises(UserError, match="unknown BVH skeleton"):
        load_recording(tmp_path / "other.bvh")


@pytest.mark.parametrize("form", ["npz", "corpus", "bvh"])
def test_cli_enroll_equals_one_forward_pass(tmp_path, run, model, capsys, form):
    dv = smooth_dirvec(220, seed=4)
    if form == "npz":
        save_motion(tmp_path / "rec.npz", dv)
        rec = str(tmp_path / "rec.npz")
    elif form == "corpus":
        with CorpusWriter(tmp_path / "corp") as w:
            w.add(speaker="dora", domain="mocap", split="test", dirvec=dv,
                  audio=np.zeros(220 * 16000 // 15, np.float32), id="dora-1")
        rec = f"{tmp_path / 'corp'}::dora-1"
    else:
        write_bvh(tmp_path / "rec.bvh", dv)
        rec = str(tmp_path / "rec.bvh")
    out = tmp_path / "d.style.npz"
    assert cli(["enroll", rec, "--model", str(run), "--out", str(out), "--start", "2"]) == 0
    s = load_style(out)
    net, info = model
    expect = enroll(net, load_recording(rec).dirvec, start=30, mean_dir_vec=info.mean_dir_vec)
    assert np.array_equal(s.embedding, expect) and s.model_fingerprint == info.fingerprint
    assert s.provenance["frames"] == [30, 174] and s.provenance["source"]["path"] == rec
    assert (s.speaker == "dora") == (form == "corpus")
    text = capsys.readouterr().out
    assert f"|s| = {s.norm:.4f}" in text and "ms" in text


def test_cli_enroll_errors_exit_2_without_output(tmp_path, run, capsys):
    save_motion(tmp_path / "short.npz", smooth_dirvec(143))
    save_motion(tmp_path / "ok.npz", smooth_dirvec(150))
    prior = tmp_path / "prior"
    prior.mkdir()
    net, cfg = make_run(tmp_path / "tmp_run")
    checkpoint.save(prior / "model.safetensors", net.prior, kind="prior", cfg=cfg)
    out = tmp_path / "s.style.npz"
    cases = [
        ([str(tmp_path / "short.npz")], "144 frames"),
        ([str(tmp_path / "ok.npz"), "--start", "1"], "135 frames"),
        ([str(tmp_path / "missing.npz")], "no such recording"),
    ]
    for extra, needle in cases:
        assert cli(["enroll", *extra, "--model", str(run), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("cospeech enroll: error:") and needle in err
    assert cli(["enroll", str(tmp_path / "ok.npz"), "--model", str(prior), "--out", str(out)]) == 2
    assert "'prior' checkpoint" in capsys.readouterr().err
    assert cli(["enroll", str(tmp_path / "ok.npz"), "--model", str(tmp_path / "norun"), "--out", str(out)]) == 2
    assert cli(["enroll", str(tmp_path / "ok.npz"), "--model", str(run), "--out", str(tmp_path / "s.txt")]) == 2
    assert cli(["enroll", str(tmp_path / "ok.npz"), "--model", str(run),
                "--out", str(tmp_path / "nodir" / "s.style.npz")]) == 2
    assert not out.exists() and not list(tmp_path.glob(".*"))
