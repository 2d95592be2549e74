"""Review (excluded intervals), anonymised export, voice transform, and the capture CLI."""

import json

import numpy as np
import pytest
import soundfile as sf
from scipy.signal import find_peaks

import cospeech.cli as cli
from cospeech import skeleton
from cospeech.capture.anonymize import transform_voice
from cospeech.capture.folder import read_meta
from cospeech.capture.review import parse_intervals, parse_time
from cospeech.capture.session import SessionError
from cospeech.capture.store import TakeStore
from cospeech.capture.synthetic import client_meta, write_synthetic_session, xr_frames

from browser.quest_helpers import known_motion, speechy_audio


@pytest.fixture
def capture_cli(monkeypatch):
    monkeypatch.setattr(cli, "COMMANDS", ("capture",))
    return lambda *argv: cli.main(["capture", *map(str, argv)])


@pytest.fixture
def session(tmp_path):
    P = skeleton.dirvec_to_positions(known_motion(90))
    return write_synthetic_session(tmp_path / "takes", xr_frames(P, rate=30), speechy_audio(6.0),
                                   speaker="P07")


def test_parse_times_and_intervals():
    assert parse_time("75") == 75 and parse_time("1:15") == 75 and parse_time("0:01:15.5") == 75.5
    assert parse_intervals("0:00-0:07,3:10-3:30") == [[0.0, 7.0], [190.0, 210.0]]
    assert parse_intervals("5-9, 1-6") == [[1.0, 9.0]]
    for bad in ("1:75-2:00", "abc-1", "7-3", "1-2-3", "-5", "1:-2"):
        with pytest.raises(SessionError):
            parse_intervals(bad)


def test_review_cli_sets_adds_and_clears(capture_cli, session, capsys):
    assert capture_cli("review", session, "--exclude", "0:00-0:07,3:10-3:30") == 0
    assert read_meta(session)["excluded"] == [[0.0, 7.0], [190.0, 210.0]]
    out = capsys.readouterr().out
    assert "excluded: 0:00.00-0:07.00, 3:10.00-3:30.00" in out and "tracked: head 100%" in out
    assert capture_cli("review", session, "--exclude", "0:06-0:08", "--add") == 0
    assert read_meta(session)["excluded"] == [[0.0, 8.0], [190.0, 210.0]]
    assert capture_cli("review", session, "--clear") == 0
    assert read_meta(session)["excluded"] == []
    assert capture_cli("review", session, "--exclude", "9-3") == 2
    assert "is not before end" in capsys.readouterr().err
    assert capture_cli("review", session.parent / "nope") == 2


def _f0(x, sr, at):
    seg = x[int(at * sr):int((at + 0.1) * sr)]
    ac = np.correlate(seg, seg, "full")[len(seg) - 1:]
    lo, hi = int(sr / 400), int(sr / 60)
    return sr / (lo + np.argmax(ac[lo:hi]))


def _bursts(x, sr):
    e = np.convolve(x.astype(np.float64) ** 2, np.ones(int(0.025 * sr)) / int(0.025 * sr), "same")
    p, _ = find_peaks(e, distance=int(0.3 * sr), height=e.max() * 0.3)
    return p / sr


def test_voice_transform_keeps_timing_and_changes_pitch():
    sr = 16000
    t = np.arange(3 * sr) / sr
    voiced = sum(np.sin(2 * np.pi * 140 * k * t) / k for k in range(1, 25))
    env = sum(np.exp(-0.5 * ((t - c) / 0.08) ** 2) for c in (0.5, 1.3, 2.2))
    x = (0.2 * voiced * env / np.abs(voiced).max()).astype(np.float32)
    y = transform_voice(x, sr, pitch_semitones=3.0, formant_ratio=1.12)
    assert len(y) == len(x) and y.dtype == np.float32
    assert abs(_f0(y, sr, 0.45) / _f0(x, sr, 0.45) - 2 ** (3 / 12)) < 0.03
    assert np.allclose(_bursts(x, sr), _bursts(y, sr), atol=0.02)
    long = np.tile(x, 9)  # 27 s: processed in cross-faded blocks
    assert len(transform_voice(long, sr)) == len(long)
    with pytest.raises(Exception, match="semitones"):
        transform_voice(x, sr, pitch_semitones=30)


def test_export_anonymize_strips_metadata_and_transforms_voice(capture_cli, session, tmp_path):
    out = tmp_path / "shared"
    assert capture_cli("export", session, "--out", out, "--anonymize") == 0
    meta, orig = read_meta(out), read_meta(session)
    assert meta["id"] != orig["id"] and meta["speaker"] is None
    for key in ("device", "created_utc", "finished_utc", "client"):
        assert key not in meta
    text = (out / "meta.json").read_text()
    assert "cospeech-synthetic" not in text and "P07" not in text and meta["anonymized"]["voice"]["pitch_semitones"] == 3.0
    assert (out / "motion.jsonl").read_bytes() == (session / "motion.jsonl").read_bytes()
    a, sr = sf.read(out / "audio.wav")
    b, sr0 = sf.read(session / "audio.wav")
    assert sr == sr0 and len(a) == len(b)
    assert _f0(a, sr, 1.0) / _f0(b, sr, 1.0) > 1.1
    assert capture_cli("export", session, "--out", out) == 2  # exists, not empty
    plain = tmp_path / "copy"
    assert capture_cli("export", session, "--out", plain) == 0
    assert read_meta(plain) == orig


def test_recover_cli_finalises_interrupted_takes(capture_cli, tmp_path, capsys):
    store = TakeStore(tmp_path / "takes")
    sid = store.create(json.dumps(client_meta()).encode())["id"]
    P = skeleton.dirvec_to_positions(known_motion(30))
    lines = "".join(json.dumps(f) + "\n" for f in xr_frames(P, rate=30)).encode()
    store.put_chunk(sid, "motion", 0, lines)
    store.put_chunk(sid, "audio", 0, bytes(48000 * 2 * 2))
    assert capture_cli("recover", tmp_path / "takes") == 0
    assert json.loads(capsys.readouterr().out.splitlines()[0])["id"] == sid
    assert read_meta(tmp_path / "takes" / sid)["recovered"] is True
    assert capture_cli("recover", tmp_path / "takes") == 0
    assert "no unfinished takes" in capsys.readouterr().out


def test_capture_cli_help_and_serve_errors(capture_cli, capsys, tmp_path):
    for sub in ([], ["serve"], ["review"], ["export"], ["recover"]):
        with pytest.raises(SystemExit) as e:
            capture_cli(*sub, "--help")
        assert e.value.code == 0 and "usage:" in capsys.readouterr().out
    assert capture_cli("serve", "--out", tmp_path, "--port", "70000") == 2
    assert capture_cli("serve", "--out", tmp_path, "--token", "short") == 2
    assert "at least 16" in capsys.readouterr().err
