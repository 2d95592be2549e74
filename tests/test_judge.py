"""SRA judges (`cospeech train judge`): held-in identities only, independent weights, human and robot space."""

import json

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter1d

import cospeech.cli
from cospeech import checkpoint, skeleton
from cospeech.config import build_config
from cospeech.data import Corpus, CorpusWriter
from cospeech.errors import UserError
from cospeech.eval.scorers import Judge
from cospeech.models.style_encoder import SpeakerClassifier
from cospeech.robot import retarget
from cospeech.training.recipes.encoder import encoder_recipe
from cospeech.training.recipes.judge import (SEED_OFFSET, RobotWindows, held_in_splits, judge_config,
                                             judge_identification, judge_inputs, judge_recipe, judge_windows)

TINY = ["style.hidden=16", "style.mid=16", "style.heads=2", "style.embed_dim=16", "train.batch_size=16"]
SETS = [a for s in TINY for a in ("--set", s)]


def person_clip(T, speaker, take):
    """Smooth motion near the mean pose whose amplitude and tempo depend on the speaker."""
    rng = np.random.default_rng([speaker, take])
    sigma, amp = 2.0 + 1.5 * (speaker % 3), 0.15 + 0.1 * (speaker % 4)
    noise = gaussian_filter1d(rng.normal(0, 1, (T + 40, 126)), sigma, axis=0)[20:20 + T]
    d = skeleton.normalize_vectors(skeleton.MEAN_DIR_VEC[None] + amp * noise / noise.std())
    return d.astype(np.float32), np.zeros(round(T / 15 * 16000), np.float32)


pytestmark = pytest.mark.usefixtures("one_thread")  # see conftest.one_thread


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """prior: 3 speakers x 2 clips; encoder: 3 video speakers x 2 clips; test: 3 unseen speakers x 2 clips."""
    path = tmp_path_factory.mktemp("judge") / "corpus"
    with CorpusWriter(path) as w:
        for k in range(3):
            for take in range(2):
                w.add(speaker=f"p{k}", domain="mocap", split="prior", dirvec=(c := person_clip(120, k, take))[0],
                      audio=c[1])
                w.add(speaker=f"v{k}", domain="video", split="encoder",
                      dirvec=(c := person_clip(80, 10 + k, take))[0], audio=c[1])
                w.add(speaker=f"t{k}", domain="mocap", split="test", dirvec=(c := person_clip(100, 20 + k, take))[0],
                      audio=c[1])
    return path


@pytest.fixture(scope="module")
def human_run(corpus, tmp_path_factory):
    run = tmp_path_factory.mktemp("judge_h") / "run"
    assert cospeech.cli.main(["train", "judge", "--data", str(corpus), "--out", str(run), *SETS,
                              "--epochs", "2", "--quiet"]) == 0
    return run


@pytest.fixture(scope="module")
def robot_run(corpus, tmp_path_factory):
    run = tmp_path_factory.mktemp("judge_r") / "run"
    assert cospeech.cli.main(["train", "judge", "--data", str(corpus), "--out", str(run), "--space", "robot",
                              "--kind", "tcn", *SETS, "--epochs", "2", "--quiet"]) == 0
    return run


def test_only_held_in_splits():
    assert held_in_splits() == ("encoder", "prior")
    with pytest.raises(UserError, match="test"):
        held_in_splits(["prior", "test"])
    with pytest.raises(UserError, match="'val'"):  # the validation people are held out of every training split
        held_in_splits(["encoder", "val"])


def test_cli_refuses_the_test_split(corpus, tmp_path, capsys):
    rc = cospeech.cli.main(["train", "judge", "--data", str(corpus), "--out", str(tmp_path / "r"),
                            "--split", "prior,test", *SETS, "--quiet"])
    assert rc == 2 and "test" in capsys.readouterr().err


def test_judge_weights_are_independent_of_the_style_encoder(corpus):
    cfg = build_config(preset_name="tiny", overrides=TINY)
    jcfg = judge_config(cfg, space="human", epochs=3)
    assert jcfg.train.seed == cfg.train.seed + SEED_OFFSET["human"] and jcfg.train.epochs == 3
    assert judge_config(cfg, space="robot").train.seed != jcfg.train.seed
    enc = encoder_recipe(cfg, corpus).model.encoder.state_dict()
    judge = judge_recipe(jcfg, corpus, space="human").model.encoder.state_dict()
    assert set(enc) == set(judge)
    assert not any(torch.equal(enc[k], judge[k]) for k in enc if enc[k].dim() > 1)


def test_human_judge_checkpoint(corpus, human_run):
    info = checkpoint.read_info(human_run)
    assert info.kind == "judge" and info.extra["space"] == "human" and info.extra["in_dim"] == 126
    assert info.extra["speakers"] == ["p0", "p1", "p2", "v0", "v1", "v2"] and info.extra["n_speakers"] == 6
    assert info.extra["splits"] == ["encoder", "prior"] and info.extra["mean"] is None
    lines = [json.loads(x) for x in (human_run / "validation.jsonl").read_text().splitlines()]
    last = lines[-1]  # the accuracy is a whole number of the validation windows
    assert lines and last["windows"] > 0 and abs(last["val_acc"] * last["windows"] - round(last["val_acc"] * last["windows"])) < 1e-6
    model, _ = checkpoint.load(human_run)
    assert isinstance(model, SpeakerClassifier) and model.encoder.in_dim == 126
    judge = Judge(human_run)
    assert judge.space == "human" and judge.speakers == info.extra["speakers"]
    dirvec = next(Corpus(corpus).clips(split="test")).dirvec
    w = np.stack([dirvec[s:s + 34] for s in (0, 10, 20)])
    e = judge.embed(w)
    assert e.shape == (3, 16) and np.allclose(np.linalg.norm(e, axis=1), 1.0, atol=1e-5)
    with pytest.raises(UserError):
        Judge(human_run, space="robot")


def test_robot_windows_are_the_retargeted_clip_windows(corpus):
    data = judge_windows(corpus, space="robot", val_fraction=0.2)
    ds: RobotWindows = data.train.dataset
    assert len(data.train) and len(data.val) and data.mean.shape == (8,)
    assert not set(data.train.indices) & set(data.val.indices)
    c = Corpus(corpus)
    i = data.train.indices[3]
    cid, s = ds.index[i]
    want = retarget(np.asarray(c.clip(cid).dirvec), check=False).angles[s:s + 34].astype(np.float32)
    item = ds[i]
    assert item["motion"].shape == (34, 8)
    np.testing.assert_allclose(item["motion"].numpy(), want - data.mean, atol=1e-6)
    train_mean = np.mean([ds.raw(j).mean(0) for j in data.train.indices], axis=0)
    np.testing.assert_allclose(data.mean, train_mean, atol=1e-6)
    x = judge_inputs(c.clip(cid).dirvec, space="robot", mean=data.mean)
    np.testing.assert_allclose(x[s // 10], want - data.mean, atol=1e-6)


def test_robot_judge_checkpoint_and_scorer(corpus, robot_run):
    info = checkpoint.read_info(robot_run)
    assert info.kind == "judge" and info.extra["space"] == "robot" and info.extra["in_dim"] == 8
    assert info.config.style.kind == "tcn" and len(info.extra["mean"]) == 8
    judge = Judge(robot_run)
    assert judge.space == "robot" and judge.dim == 8
    np.testing.assert_allclose(judge.mean, info.extra["mean"], atol=1e-7)
    angles = retarget(next(Corpus(corpus).clips(split="test")).dirvec).angles
    e = judge.embed(np.stack([angles[0:34], angles[10:44]]))
    assert e.shape == (2, 16) and np.allclose(np.linalg.norm(e, axis=1), 1.0, atol=1e-5)
    with pytest.raises(UserError):
        judge.embed(np.zeros((2, 34, 126)))


def test_in_memory_robot_judge_carries_its_normaliser(corpus):
    cfg = judge_config(build_config(preset_name="tiny", overrides=TINY), space="robot")
    recipe = judge_recipe(cfg, corpus, space="robot")
    judge = Judge(recipe.model)
    assert judge.space == "robot"
    np.testing.assert_allclose(judge.mean, recipe.extra["mean"], atol=1e-7)


@pytest.mark.parametrize("space", ["human", "robot"])
def test_identification_of_unseen_speakers(corpus, human_run, robot_run, space):
    run = human_run if space == "human" else robot_run
    model, info = checkpoint.load(run)
    mean = info.mean_dir_vec if space == "human" else np.asarray(info.extra["mean"])
    r = judge_identification(model, corpus, space=space, mean=mean, split="test", domain="mocap")
    assert r["speakers"] == 3 and r["chance"] == pytest.approx(1 / 3)
    assert r["windows"] == 3 * 7 and set(r["per_speaker"]) == {"t0", "t1", "t2"}
    # 7 query windows per speaker: the pooled rate is the mean of the per-speaker rates
    assert r["window_acc"] == pytest.approx(np.mean(list(r["per_speaker"].values())))
    with pytest.raises(UserError):
        judge_identification(model, corpus, space=space, mean=mean, split="prior", domain="video")


def test_identification_golden_cases(human_run, tmp_path):
    """People who each hold their own still pose are always found (every window, hence the prototype,
    embeds the same); two people holding the same pose tie, and the tie goes to the first: 1/2 for them."""
    path = tmp_path / "twins"
    rng = np.random.default_rng(0)
    poses = [skeleton.normalize_vectors(skeleton.MEAN_DIR_VEC + 0.3 * rng.normal(size=126)) for _ in range(3)]
    with CorpusWriter(path) as w:
        for name, k in (("a", 0), ("b", 1), ("c", 2), ("d", 2)):  # c and d: the same pose
            d = np.repeat(poses[k][None], 100, axis=0).astype(np.float32)
            for _ in range(2):
                w.add(speaker=name, domain="mocap", split="test", dirvec=d, audio=np.zeros(106667, np.float32))
    model, info = checkpoint.load(human_run)
    r = judge_identification(model, path, space="human", mean=info.mean_dir_vec, split="test", domain="mocap")
    assert r["per_speaker"] == {"a": 1.0, "b": 1.0, "c": 1.0, "d": 0.0}
    assert r["window_acc"] == pytest.approx(0.75) and r["chance"] == 0.25
