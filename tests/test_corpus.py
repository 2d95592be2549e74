"""Corpus format: round trip, append, filters, memmaps, atomicity, bad corpora."""

import json
import os
import pickle
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from cospeech.data import Corpus, CorpusError, CorpusWriter
from cospeech.data.corpus_format import INDEX
from cospeech.errors import UserError


def make_clip(n_frames, seed=0):
    """(T, 126) unit dirvecs and the matching 16 kHz audio."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n_frames, 42, 3))
    dirvec = (v / np.linalg.norm(v, axis=-1, keepdims=True)).reshape(n_frames, 126).astype(np.float32)
    audio = rng.uniform(-0.5, 0.5, round(n_frames / 15 * 16000)).astype(np.float32)
    return dirvec, audio


CLIPS = [  # speaker, domain, split, frames
    ("alice", "mocap", "prior", 100), ("alice", "mocap", "test", 60),
    ("bob", "quest", "prior", 80), ("carol", "video", "encoder", 50),
]


def write(path, clips=CLIPS, append=False, seed0=0, **kw):
    data = {}
    with CorpusWriter(path, meta={"source": "test"}, append=append, **kw) as w:
        for k, (spk, dom, split, n) in enumerate(clips):
            dv, au = make_clip(n, seed0 + k)
            cid = w.add(speaker=spk, domain=dom, split=split, dirvec=dv, audio=au,
                        words=[("hello", 0.1, 0.4), ("world", 0.5, 0.9)] if k == 0 else None,
                        meta={"k": k})
            data[cid] = (dv, au)
    return data


@pytest.fixture
def corpus_dir(tmp_path):
    path = tmp_path / "c"
    return path, write(path)


def test_round_trip_exact(corpus_dir):
    path, data = corpus_dir
    c = Corpus(path)
    assert len(c) == 4 and c.meta == {"source": "test"}
    for clip in c.clips():
        dv, au = data[clip.id]
        assert np.array_equal(clip.dirvec, dv) and np.array_equal(clip.audio, au)
        assert clip.dirvec.dtype == np.float32 and clip.dirvec.shape == dv.shape
        assert (clip.fps, clip.sr) == (15, 16000)
    first = next(c.clips())
    assert first.id == "alice-00000" and first.meta == {"k": 0}
    assert first.words == [("hello", 0.1, 0.4), ("world", 0.5, 0.9)]
    assert c.clip("bob-00000").words == []
    s = c.summary()
    assert s["clips"] == 4 and s["speakers"] == 3
    assert s["hours"] == pytest.approx(290 / 15 / 3600)
    assert s["splits"]["prior"] == {"clips": 2, "speakers": 2, "hours": pytest.approx(180 / 15 / 3600)}
    assert s["domains"]["video"]["clips"] == 1


def test_dirvec_is_memmap(corpus_dir):
    clip = next(Corpus(corpus_dir[0]).clips())
    for arr in (clip.dirvec, clip.audio, clip.motion(10, 20)):
        assert isinstance(arr, np.memmap) or isinstance(arr.base, np.memmap)
        assert not arr.flags.writeable


def test_filters_and_speakers(corpus_dir):
    c = Corpus(corpus_dir[0])
    assert c.speakers() == ["alice", "bob", "carol"]
    assert c.speakers(split="prior") == ["alice", "bob"]
    assert c.speakers(domain="video") == ["carol"]
    assert [x.id for x in c.clips(speaker="alice")] == ["alice-00000", "alice-00001"]
    assert {x.speaker for x in c.clips(split=["prior", "encoder"])} == {"alice", "bob", "carol"}
    assert [x.split for x in c.clips(domain="mocap", split="test")] == ["test"]
    assert list(c.clips(speaker="nobody")) == []


def test_append_adds_shards_and_keeps_old(corpus_dir):
    path, data = corpus_dir
    with pytest.raises(CorpusError, match="append=True"):
        CorpusWriter(path)
    more = write(path, [("dave", "mocap", "test", 40), ("alice", "mocap", "prior", 45)],
                 append=True, seed0=10)
    c = Corpus(path)
    assert len(c) == 6 and "alice-00002" in more
    assert sorted(os.listdir(path)).count("motion-0001.f32") == 1
    for cid, (dv, au) in {**data, **more}.items():
        assert np.array_equal(c.clip(cid).dirvec, dv) and np.array_equal(c.clip(cid).audio, au)


def test_shard_rollover(tmp_path):
    data = write(tmp_path / "c", shard_bytes=100 * 126 * 4)
    c = Corpus(tmp_path / "c")
    assert len({e["motion"]["shard"] for e in c.entries}) > 1
    for cid, (dv, au) in data.items():
        assert np.array_equal(c.clip(cid).dirvec, dv) and np.array_equal(c.clip(cid).audio, au)


def test_pickle_drops_memmaps(corpus_dir):
    c = Corpus(corpus_dir[0])
    _ = next(c.clips()).dirvec
    c2 = pickle.loads(pickle.dumps(c))
    assert len(pickle.dumps(c)) < 20000
    assert np.array_equal(c2.clip("bob-00000").dirvec, c.clip("bob-00000").dirvec)


def test_exception_inside_writer_keeps_previous(corpus_dir):
    path, data = corpus_dir
    before = sorted(os.listdir(path))
    index = (path / INDEX).read_bytes()
    with pytest.raises(RuntimeError):
        with CorpusWriter(path, append=True) as w:
            dv, au = make_clip(70, 99)
            w.add(speaker="eve", domain="mocap", split="test", dirvec=dv, audio=au)
            raise RuntimeError("boom")
    assert sorted(os.listdir(path)) == before and (path / INDEX).read_bytes() == index
    assert set(Corpus(path).speakers()) == {"alice", "bob", "carol"}


def test_exception_in_new_corpus_leaves_no_corpus(tmp_path):
    with pytest.raises(RuntimeError):
        with CorpusWriter(tmp_path / "new") as w:
            dv, au = make_clip(40)
            w.add(speaker="a", domain="mocap", split="test", dirvec=dv, audio=au)
            raise RuntimeError
    with pytest.raises(CorpusError, match="not a corpus"):
        Corpus(tmp_path / "new")
    write(tmp_path / "new")  # the directory is reusable
    assert len(Corpus(tmp_path / "new")) == 4


KILLED_WRITER = textwrap.dedent("""
    import sys, time, json
    import numpy as np
    import cospeech.data.corpus_writer as writer
    path, stage = sys.argv[1], sys.argv[2]
    rng = np.random.default_rng(0)
    v = rng.normal(size=(60, 42, 3)); v /= np.linalg.norm(v, axis=-1, keepdims=True)
    dv, au = v.reshape(60, 126).astype(np.float32), np.zeros(64000, np.float32)
    if stage == "index":
        def dump(obj, f, **kw):  # write half an index, then hang
            text = json.dumps(obj)
            f.write(text[:len(text) // 2]); f.flush()
            print("ready", flush=True); time.sleep(60)
        writer.json.dump = dump
    w = writer.CorpusWriter(path, append=True)
    for k in range(3):
        w.add(speaker="zed", domain="mocap", split="test", dirvec=dv, audio=au)
    if stage == "shards":
        w._set["motion"][1].flush()
        print("ready", flush=True); time.sleep(60)
    w.close()
""")


@pytest.mark.parametrize("stage", ["shards", "index"])
def test_sigkill_mid_write_keeps_previous(corpus_dir, stage):
    path, data = corpus_dir
    index = (path / INDEX).read_bytes()
    proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(path), stage],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        assert "motion-0001.f32" in os.listdir(path)  # the writer really was mid-write
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    assert (path / INDEX).read_bytes() == index
    c = Corpus(path)
    assert len(c) == 4 and "zed" not in c.speakers()
    for cid, (dv, _) in data.items():
        assert np.array_equal(c.clip(cid).dirvec, dv)
    more = write(path, [("zed", "mocap", "test", 40)], append=True, seed0=5)  # cleans leftovers
    assert not [n for n in os.listdir(path) if n.endswith(".tmp")]
    assert len(Corpus(path)) == 5 and list(more) == ["zed-00000"]
    Corpus(path).validate(deep=True)


def test_second_writer_is_refused(corpus_dir):
    with CorpusWriter(corpus_dir[0], append=True):
        with pytest.raises(CorpusError, match="another writer"):
            CorpusWriter(corpus_dir[0], append=True)


# ---------------------------------------------------------------------------
# bad input at add time
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("change, message", [
    (dict(fps=30), "30 fps.*resample first"),
    (dict(sr=48000), "48000 Hz.*resample first"),
    (dict(domain="studio"), "domain 'studio' is not one of mocap, quest, video"),
    (dict(audio=np.zeros(16000, np.float32)), "disagree in length"),
    (dict(audio=np.full(16000 * 4, np.nan, np.float32)), "finite 1-D"),
    (dict(audio=np.zeros((2, 64000), np.float32)), "finite 1-D"),
    (dict(dirvec=np.ones((60, 126), np.float32)), "not unit vectors"),
    (dict(dirvec=np.ones((60, 125), np.float32)), r"\(T, 126\)"),
    (dict(speaker=""), "speaker must be a non-empty string"),
    (dict(words=[("a", 2.0, 1.0)]), "start <= end"),
    (dict(meta={"x": object()}), "JSON"),
])
def test_bad_clip_rejected_on_add(tmp_path, change, message):
    dv, au = make_clip(60)
    kw = {**dict(speaker="a", domain="mocap", split="test", dirvec=dv, audio=au), **change}
    with CorpusWriter(tmp_path / "c") as w:
        with pytest.raises(CorpusError, match=message):
            w.add(**kw)
        w.add(speaker="a", domain="mocap", split="test", dirvec=dv, audio=au, id="x")
        with pytest.raises(CorpusError, match="duplicate clip id 'x'"):
            w.add(speaker="a", domain="mocap", split="test", dirvec=dv, audio=au, id="x")
    assert issubclass(CorpusError, UserError)


# ---------------------------------------------------------------------------
# bad corpora on disk
# ---------------------------------------------------------------------------

def edit_index(path, fn):
    d = json.loads((path / INDEX).read_text())
    fn(d)
    (path / INDEX).write_text(json.dumps(d))


def test_truncated_shard(corpus_dir):
    path = corpus_dir[0]
    f = path / "motion-0000.f32"
    os.truncate(f, f.stat().st_size - 100)
    with pytest.raises(CorpusError, match="motion-0000.f32: truncated shard"):
        Corpus(path)


def test_missing_shard(corpus_dir):
    (corpus_dir[0] / "audio-0000.f32").unlink()
    with pytest.raises(CorpusError, match="missing shard file audio-0000.f32"):
        Corpus(corpus_dir[0])


def test_nan_found_lazily_and_by_validate(corpus_dir):
    path = corpus_dir[0]
    c0 = Corpus(path)
    bob = c0.clip("bob-00000")
    off = (bob._e["motion"]["offset"] + 5) * 126 * 4
    with open(path / "motion-0000.f32", "r+b") as f:
        f.seek(off)
        f.write(np.float32(np.nan).tobytes())
    c = Corpus(path)  # opening reads no arrays
    assert np.array_equal(c.clip("alice-00000").dirvec, corpus_dir[1]["alice-00000"][0])
    with pytest.raises(CorpusError, match=r"clip 'bob-00000' \(motion-0000.f32\).*NaN"):
        c.clip("bob-00000").dirvec
    c.clip("bob-00000").motion(10, 40)  # the rest of the clip still reads
    with pytest.raises(CorpusError, match="bob-00000"):
        c.validate(deep=True)
    assert c.validate(deep=False) == 4


def test_nan_in_audio(corpus_dir):
    path = corpus_dir[0]
    ref = Corpus(path).clip("carol-00000")._e["audio"]
    with open(path / ref["shard"], "r+b") as f:
        f.seek((ref["offset"] + 3) * 4)
        f.write(np.float32(np.inf).tobytes())
    with pytest.raises(CorpusError, match="carol-00000.*audio samples 0-.*NaN or infinite"):
        Corpus(path).clip("carol-00000").audio


@pytest.mark.parametrize("fn, message", [
    (lambda d: d["clips"][1].update(n_samples=1000), "clip 'alice-00001'.*disagree in length"),
    (lambda d: d["clips"][2].update(fps=30), "clip 'bob-00000'.*30 fps.*resample first"),
    (lambda d: d.update(version=7), "unknown corpus format version 7"),
    (lambda d: d.update(format="other"), "not a cospeech-corpus index"),
    (lambda d: d["clips"][3].update(n_frames=10 ** 6, n_samples=16000 * 10 ** 6 // 15),
     "clip 'carol-00000'.*motion lies outside motion-0000.f32"),
    (lambda d: d["clips"][0].pop("motion"), "clip #0 has a malformed entry"),
    (lambda d: d["clips"][1].update(id="alice-00000"), "duplicate clip id 'alice-00000'"),
])
def test_bad_index(corpus_dir, fn, message):
    path = corpus_dir[0]
    edit_index(path, fn)
    with pytest.raises(CorpusError, match=message):
        Corpus(path)


def test_corrupt_json(corpus_dir):
    path = corpus_dir[0]
    (path / INDEX).write_text((path / INDEX).read_text()[:-20])
    with pytest.raises(CorpusError, match="corpus.json: corrupt index, not JSON"):
        Corpus(path)


def test_missing_and_non_corpus_dirs(tmp_path):
    with pytest.raises(CorpusError, match="no such corpus directory"):
        Corpus(tmp_path / "nope")
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "notes.txt").write_text("hi")
    with pytest.raises(CorpusError, match="not a corpus"):
        Corpus(tmp_path / "x")
    with pytest.raises(CorpusError, match="non-empty directory"):
        CorpusWriter(tmp_path / "x")


def test_the_documented_public_names():
    """`from cospeech.data import Corpus` (the documented name) works, without importing torch."""
    import subprocess
    import sys
    code = ("import sys; from cospeech.data import Clip, Corpus, CorpusError, CorpusWriter; "
            "import cospeech.data.corpus as c, cospeech.data.corpus_writer as w; "
            "assert Corpus is c.Corpus and CorpusWriter is w.CorpusWriter; "
            "print('torch' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
