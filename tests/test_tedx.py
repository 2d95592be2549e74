"""TED-Expressive adapter: pickled lmdbs (numpy 1 and 2) and the original pyarrow release."""

from __future__ import annotations

import base64
import os
import pickle
import subprocess
import sys
import zlib

import numpy as np
import pytest

from cospeech import cli
from cospeech.data.corpus import Corpus
from cospeech.data.bvh.to_ted import SWAP_LR
from cospeech.data.sources import tedx
from cospeech.errors import UserError
from cospeech.skeleton import dirvec_to_positions
from test_sources_make import ARM_BONES, angle_deg, world_motion

lmdb = pytest.importorskip("lmdb")

# A real value of the original release's format: pyarrow 11 `pyarrow.serialize` of
# {'vid': 'pa', 'framerate': 15.0, 'clips': [{'skeletons_3d': zeros (2, 43, 3), 'audio_raw':
# zeros (8,), 'words': [['hi', 0.1, 0.2]], 'start_time': 0.0, 'end_time': 0.1}]}, zlib + base64.
PYARROW_VALUE = zlib.decompress(base64.b64decode(
    "eNrtVzFMGzEUte8u4VRdo6uUVhFCagYGpKIKVCFlqARjBgaGDgyoEDVBjQgQJVegEgMDA0OHjLRiyNAhAwNDByp17EAlhg6M"
    "DIyMjKgJSb/PduL7Z3Igqk5x5PPZ7/3vf8/n7wshvBii7UBJxwlx/d4j4pA4iREb7qBQC/oEejZcLXGFYdHO/ul0oJdIwX1a"
    "jDG/hzFCxkS/VKx6zNUF53Y5RPip8XEnCfcpxb8reJOThOwC55jzHuO5DuAmKfpFr7DK/H4D7qWIjXFlLKxm4ZKGemUSMiHG"
    "NnKlKrPbbfZitJQY2TxAJ6+bEbGCwwng5Jt6XebNXiwy1uumXpdGM1qXA+D8bup1WTLCupwybkuviwP8M5hggYR1OWj11+UN"
    "x00WWxJxMlDf3jDcINutaP3KwPna0uvn0rB+mRu9fpd3mOscOC63T4zA2KjgsWfaYesFdRzN11DmM5EWCzf9dVhucx12OS+m"
    "401B9QAX81Adh63PPuCnEZwfgF9xjsE4IwrH12CK7W0H6pC/t5kp03u03d9vEvBsW79Gc8p7tVL46L8/5239Gn1q99dhG/Cj"
    "iFjqgJ9FcH4Cft3urU0qtDZxeP44/Lgyo53+cSUBz3b6z5kBvNTpaTSm5gFlj0mNbD/z2mIdwlodR8TUAPw8IqZTwF1A2LMO"
    "+ZndFXmf26Q0Npb/4+dENsb9suKQZ+KkcHxPxLR8+zoVBDhBUoBY4iwZMfne68LCP1Hm4zrwIuNwSbC4iJdCuOzLvZnuxhue"
    "U+1LvzOifSLaeeRvCfkrI39lFN8WOm93EH8H8fcQvofwGtJrH+lVR/Z1ZN9AuOzHRHskWrnOJ4h/gnS+EO241JEG/aVo0N8E"
    "RfrTYHwZhGcQPkODz5+lweefQ/ZzyH6eovWkaD2RfRnZb1G0nogv+/J9qiG8RsPv9XO0L3QF42ZEnzyQTx/Yj/IXi+iTB/KN"
    "fxzvffUy7hmPnINSGuAYCHdEbtoo5pcrudVCJecV3pWK5aq0Mcy+mpRz6sjLGTkPvUVzSnsRqd98lsJjMT2FOiy+oVguqK4U"
    "SgVvfa26+Cqf+5Avri9Wcpub65V8terlKt6iV1wtFNbyfstPIMM0Ndro7mk//QzjVp0Z8r7I7798ZuX7NG9/TUuOHO/4Z2m4"
    "sPFrop6Dw8Fz0LL8M8dWBSIJOP+HfA47fxMi3EPxXaieYaqdr7MRzE+Wgs0q3xWXEJejeU9tmNEW/90Y/iKEJ7u4q3lPSeDb"
    "KGrXDMqgDMqg3F5Y/jy+Q/5Mk+j8uSDyn5o/0yj3q/9nHE2+s/9zvvsLf3hQew=="))


def known_videos(seed=0):
    """Two videos (vid, framerate, clips); each clip's true 15 Hz dirvecs under 'want'."""
    videos = []
    for v, (vid, fps, n_clips) in enumerate((("abcXYZ_01", 30, 2), ("defUVW-02", 30, 1))):
        clips = []
        for k in range(n_clips):
            m = world_motion(90, fps, seed=seed + 10 * v + k)  # 3 s
            start = 12.0 + 5 * k
            # ExPose-like positions: any scale and offset, TED axes
            skel = (dirvec_to_positions(m) * 37.0 + np.array([3.0, -1.0, 20.0])).astype(np.float32)
            audio = (0.1 * np.sin(np.arange(48000) / 9.0)).astype(np.float32)
            words = [["before", start - 1.0, start - 0.5], ["hello", start + 0.2, start + 0.6],
                     ["world", start + 2.8, start + 3.4]]
            clips.append({"skeletons_3d": skel, "audio_raw": audio, "words": words,
                          "start_time": start, "end_time": start + 3.0, "start_frame_no": 0,
                          "end_frame_no": 90, "want": m[::2]})
        videos.append({"vid": vid, "framerate": float(fps), "clips": clips})
    return videos


def write_lmdb(path, videos, dumps=lambda v: pickle.dumps(v, protocol=4)):
    env = lmdb.open(str(path), map_size=1 << 26)
    with env.begin(write=True) as txn:
        for i, v in enumerate(videos):
            v = {**v, "clips": [{k: c[k] for k in c if k != "want"} for c in v["clips"]]}
            txn.put(f"{i:010}".encode(), dumps(v))
    env.close()


def check_recovered(corpus_dir, videos):
    c = Corpus(corpus_dir)
    assert len(c) == sum(len(v["clips"]) for v in videos)
    for i, v in enumerate(videos):
        for k, clip in enumerate(v["clips"]):
            got = c.clip(f"tedx:{i:010}:{k:03d}")
            assert got.speaker == f"ted-{v['vid']}" and got.domain == "video" and got.split == "encoder"
            assert got.n_frames == 45 and got.n_samples == 48000
            assert angle_deg(got.dirvec, clip["want"][:45]).max() < 0.01  # every bone
            assert [(w, round(s, 3)) for w, s, _ in got.words] == [("hello", 0.2), ("world", 2.8)]
            assert got.meta["vid"] == v["vid"] and got.meta["source_key"] == f"{i:010}"


def test_pickled_lmdb_recovers_known_motion_and_speakers(tmp_path):
    videos = known_videos()
    write_lmdb(tmp_path / "ted", videos)
    report = tedx.prepare_tedx(tmp_path / "ted", tmp_path / "c", workers=2, progress=False)
    assert report.ok and report.converted == 2 and report.clips == 3, report.summary()
    check_recovered(tmp_path / "c", videos)
    # the speaker rule: one id per video, clips of a video share it
    assert Corpus(tmp_path / "c").speakers() == ["ted-abcXYZ_01", "ted-defUVW-02"]
    again = tedx.prepare_tedx(tmp_path / "ted", tmp_path / "c", workers=1, progress=False)
    assert again.skipped_done == 2 and again.converted == 0


def test_other_rates_flat_layout_bad_and_mirrored_clips(tmp_path, capsys):
    m = world_motion(75, 25, seed=3)
    pos = dirvec_to_positions(m)
    good = {"skeletons_3d": pos.reshape(75, 129), "audio_raw": (np.ones(48000) * 300).astype(np.int16),
            "words": [], "start_time": 0.0, "end_time": 3.0}
    bad = {"skeletons_3d": np.zeros((10, 40, 3)), "audio_raw": np.zeros(10), "words": [],
           "start_time": 0.0, "end_time": 1.0}
    mirrored = {**good, "skeletons_3d": pos[:, SWAP_LR]}
    write_lmdb(tmp_path / "ted", [{"vid": "v1", "framerate": 25.0, "clips": [good, bad, mirrored]},
                                  {"vid": "v2", "framerate": 25.0, "clips": [bad]}])
    out = str(tmp_path / "c")
    assert cli.main(["data", "prepare", "tedx", str(tmp_path / "ted"), "--out", out, "--no-progress"]) == 1
    text = capsys.readouterr().out
    assert "0000000001: no usable clip: clip 0: skeletons_3d must be (n >= 2, 43, 3)" in text
    assert "skipped clip 1" in text and "skipped clip 2: mirrored pose" in text
    c = Corpus(out)
    got = c.clip("tedx:0000000000:000")
    # 25 -> 15 Hz interpolates positions between frames: close, not exact
    want = world_motion(75, 25, seed=3)[np.round(np.arange(45) * 25 / 15).astype(int)]
    assert angle_deg(got.dirvec, want)[:, ARM_BONES].mean() < 2.0
    assert abs(float(np.max(got.audio)) - 300 / 32767) < 1e-6  # int16 audio scaled to [-1, 1]
    tedx.prepare_tedx(tmp_path / "ted", tmp_path / "c2", mirrored="swap", workers=1, progress=False)
    fixed = Corpus(tmp_path / "c2").clip("tedx:0000000000:002")
    assert fixed.meta["mirror_fix"] == "swap"
    assert angle_deg(fixed.dirvec, got.dirvec).max() < 1e-3


def test_safe_unpickler_refuses_other_objects(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))
    write_lmdb(tmp_path / "ted", [{"vid": "x", "clips": [], "evil": Evil()}])
    report = tedx.prepare_tedx(tmp_path / "ted", tmp_path / "c", workers=1, progress=False)
    assert "refusing to unpickle" in report.failed[0][1]


def test_pyarrow_release_is_detected_with_a_migration_hint(tmp_path):
    assert tedx.payload_kind(PYARROW_VALUE) == "pyarrow"
    assert tedx.payload_kind(pickle.dumps({"a": 1}, protocol=2)) == "pickle"
    write_lmdb(tmp_path / "ted", [{"vid": "pa", "clips": []}], dumps=lambda v: PYARROW_VALUE)
    try:
        import pyarrow
        if hasattr(pyarrow, "deserialize"):
            pytest.skip("this Python still has pyarrow.deserialize")
    except ImportError:
        pass
    with pytest.raises(UserError, match="migrate-tedx"):
        tedx.prepare_tedx(tmp_path / "ted", tmp_path / "c", workers=1, progress=False)
    assert not (tmp_path / "c").exists()


@pytest.fixture(scope="session")
def pyarrow11_python(request, tmp_path_factory):
    """A Python with pyarrow 11 + numpy<2 + lmdb: $COSPEECH_PYARROW11_PYTHON, else a side venv
    built once in the pytest cache (~15 s; needs PyPI, skipped without it)."""
    given = os.environ.get("COSPEECH_PYARROW11_PYTHON")
    if given:
        return given
    if sys.version_info >= (3, 12):
        pytest.skip("pyarrow 11 has no wheels for this Python")
    cache = getattr(request.config, "cache", None)
    where = cache.mkdir("pyarrow11-venv") if cache is not None else tmp_path_factory.mktemp("pyarrow11")
    try:
        return str(tedx.ensure_side_venv(where))
    except UserError as e:
        pytest.skip(str(e))


WRITE_PYARROW_LMDB = """
import pickle, sys, lmdb, pyarrow, warnings
warnings.simplefilter("ignore")
videos = pickle.load(open(sys.argv[1], "rb"))
env = lmdb.open(sys.argv[2], map_size=1 << 26)
with env.begin(write=True) as txn:
    for i, v in enumerate(videos):
        txn.put(("%010d" % i).encode(), pyarrow.serialize(v).to_buffer().to_pybytes())
"""


@pytest.mark.slow
def test_original_pyarrow_lmdb_migrates_and_converts(tmp_path, pyarrow11_python):
    videos = known_videos(seed=4)
    plain = [{**v, "clips": [{k: c[k] for k in c if k != "want"} for c in v["clips"]]} for v in videos]
    with open(tmp_path / "videos.pkl", "wb") as f:
        pickle.dump(plain, f, protocol=2)
    subprocess.run([pyarrow11_python, "-c", WRITE_PYARROW_LMDB, str(tmp_path / "videos.pkl"),
                    str(tmp_path / "orig")], check=True)
    with pytest.raises(UserError, match="migrate-tedx"):
        tedx.prepare_tedx(tmp_path / "orig", tmp_path / "c", workers=1, progress=False)
    assert cli.main(["data", "migrate-tedx", str(tmp_path / "orig"), str(tmp_path / "migrated"),
                     "--python", pyarrow11_python]) == 0
    report = tedx.prepare_tedx(tmp_path / "migrated", tmp_path / "c", workers=1, progress=False)
    assert report.ok, report.summary()
    check_recovered(tmp_path / "c", videos)  # numpy 1.x pickles read under this numpy
    with pytest.raises(UserError, match="exists"):
        tedx.migrate_tedx(tmp_path / "orig", tmp_path / "migrated", python=pyarrow11_python)
