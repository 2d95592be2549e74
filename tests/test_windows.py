"""WindowDataset, enrollment segments and `cospeech data info`."""

import json
import pickle

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

import cospeech.cli
from cospeech.data import Corpus, CorpusWriter
from cospeech.data.windows import WindowDataset, enrollment_segments
from cospeech.enrollment import enrollment_windows
from cospeech.skeleton import MEAN_DIR_VEC
from cospeech.timebase import AUDIO_WINDOW


def unit_dirvec(n_frames, seed):
    v = np.random.default_rng(seed).normal(size=(n_frames, 42, 3))
    return (v / np.linalg.norm(v, axis=-1, keepdims=True)).reshape(n_frames, 126).astype(np.float32)


CLIPS = [  # speaker, domain, split, frames
    ("bob", "mocap", "prior", 100), ("alice", "mocap", "prior", 300),
    ("alice", "quest", "test", 30), ("carol", "video", "prior", 34),
]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    path = tmp_path_factory.mktemp("w") / "corpus"
    with CorpusWriter(path) as w:
        for k, (spk, dom, split, n) in enumerate(CLIPS):
            # audio = sample index / 1e6, so a window's first sample tells where it starts
            audio = (np.arange(round(n / 15 * 16000)) / 1e6).astype(np.float32)
            w.add(speaker=spk, domain=dom, split=split, dirvec=unit_dirvec(n, k), audio=audio)
    return Corpus(path)


def test_window_counts(corpus):
    ds = WindowDataset(corpus, speakers="bob")
    assert len(ds) == (100 - 34) // 10 + 1 == 7
    assert [s for _, s in ds.window_index()] == [0, 10, 20, 30, 40, 50, 60]
    full = WindowDataset(corpus)
    assert len(full) == 7 + 27 + 0 + 1  # 300 frames -> 27 windows, 30 frames -> none
    assert full.speakers == ["alice", "bob", "carol"] and full.n_clips == 4
    assert len(WindowDataset(corpus, split="test")) == 0
    assert len(WindowDataset(corpus, domain="mocap", stride=34)) == 2 + 8


def test_item_contents(corpus):
    ds = WindowDataset(corpus, split="prior")
    k = [c for c, _ in ds.window_index()].index("alice-00000") + 3
    item = ds[k]
    assert item["clip"] == "alice-00000" and item["start"] == 30
    assert item["speaker"] == 0 and item["speaker_name"] == "alice"
    dv = np.asarray(corpus.clip("alice-00000").dirvec)
    assert item["motion"].shape == (34, 126) and item["motion"].dtype == torch.float32
    assert torch.equal(item["motion"], torch.from_numpy(dv[30:64] - MEAN_DIR_VEC))
    assert torch.equal(item["seed"], item["motion"][:4])
    assert item["audio"].shape == (AUDIO_WINDOW,) == (36267,)
    assert ds.labels()[k] == 0


@pytest.mark.parametrize("start", [0, 10, 30, 60])
def test_audio_alignment(corpus, start):
    ds = WindowDataset(corpus, speakers="bob")
    item = ds[start // 10]
    assert item["start"] == start
    a0 = round(start / 15 * 16000)
    n_audio = round(100 / 15 * 16000)
    expect = np.zeros(AUDIO_WINDOW, np.float32)
    real = np.arange(a0, min(a0 + AUDIO_WINDOW, n_audio))
    expect[:len(real)] = (real / 1e6).astype(np.float32)
    assert np.array_equal(item["audio"].numpy(), expect)


def test_speaker_order_and_no_audio(corpus):
    ds = WindowDataset(corpus, speakers=["carol", "bob"], with_audio=False)
    assert ds.speakers == ["carol", "bob"]
    item = ds[0]
    assert "audio" not in item and item["speaker_name"] == "bob" and item["speaker"] == 1
    assert ds[-1]["speaker_name"] == "carol" and ds[-1]["speaker"] == 0
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_dataloader_with_workers(corpus):
    ds = WindowDataset(corpus.path, split="prior")
    assert len(pickle.dumps(ds)) < 50000  # index only, no arrays
    loader = DataLoader(ds, batch_size=8, shuffle=False, num_workers=2)
    batches = list(loader)
    assert sum(len(b["start"]) for b in batches) == len(ds)
    b = batches[0]
    assert b["motion"].shape == (8, 34, 126) and b["audio"].shape == (8, AUDIO_WINDOW)
    assert b["seed"].shape == (8, 4, 126) and b["speaker"].dtype == torch.int64
    got = torch.cat([x["motion"] for x in batches])
    assert torch.equal(got[5], ds[5]["motion"])


def test_enrollment_segments(corpus):
    clip = corpus.clip("alice-00000")
    segs = list(enrollment_segments(clip))
    assert [s.start for s in segs] == [0, 144]
    assert segs[1].dirvec.shape == (144, 126) and enrollment_windows(segs[1].dirvec).shape == (12, 34, 126)
    assert np.array_equal(segs[1].dirvec, np.asarray(clip.dirvec)[144:288])
    assert segs[0].speaker == "alice" and segs[0].clip == "alice-00000"
    assert len(list(enrollment_segments(clip, n=1))) == 1
    assert [s.start for s in enrollment_segments(clip, hop=50)] == [0, 50, 100, 150]
    assert list(enrollment_segments(corpus.clip("bob-00000"))) == []


@pytest.fixture
def cli(monkeypatch):
    """cospeech.cli.main restricted to the `data` command (others are built elsewhere)."""
    monkeypatch.setattr(cospeech.cli, "COMMANDS", ("data",))
    return cospeech.cli.main


def test_data_info(cli, corpus, capsys):
    assert cli(["data", "info", str(corpus.path)]) == 0
    out = capsys.readouterr().out
    assert "4 clips, 3 speakers" in out and f"{464 / 15 / 60:.1f} min" in out
    for word in ("prior", "test", "mocap", "quest", "video", "mean jerk"):
        assert word in out
    assert cli(["data", "info", str(corpus.path), "--json", "--jerk-clips", "1"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["clips"] == 4 and s["splits"]["prior"]["speakers"] == 3
    assert s["domains"]["mocap"]["clips"] == 2 and s["jerk"]["mocap"]["clips"] == 1
    assert s["jerk"]["video"]["jerk"] > 0


def test_data_info_missing_dir(cli, tmp_path, capsys):
    assert cli(["data", "info", str(tmp_path / "nope")]) == 2
    assert "no such corpus directory" in capsys.readouterr().err
