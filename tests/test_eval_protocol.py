"""Evaluation protocol inputs: data partition, settings, model layout, sections, scorers (cospeech.eval)."""

import numpy as np
import pytest
import torch
from torch import nn

from cospeech import checkpoint
from cospeech.config import build_config
from cospeech.errors import UserError
from cospeech.eval.protocol import EvalConfig, EvalModels, Span, partition, sweep_key, windows_of
from cospeech.eval.runner import resolve_sections
from cospeech.eval.scorers import FGDScorer, Judge
from cospeech.models.style_encoder import SpeakerClassifier, build_style_encoder
from cospeech.skeleton import MEAN_DIR_VEC
from conftest import smooth_dirvec

SMALL = ["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2", "style.hidden=32", "style.mid=16",
         "style.heads=2", "audio.channels=8"]


def clips(*frames, speaker="p"):
    return [{"id": f"{speaker}-{i}", "speaker": speaker, "n_frames": n} for i, n in enumerate(frames)]


def frames_of(spans):
    return {(s.clip, f) for s in spans for f in range(s.start, s.stop)}


@pytest.mark.parametrize("lengths", [(450, 450, 450), (300, 200), (400,), (450,) * 6, (144 + 34, 60)])
def test_partition_parts_are_disjoint_and_follow_the_rule(lengths):
    entries = clips(*lengths)
    enroll, proto, ev = partition(entries)
    assert enroll == Span("p-0", 0, 144)
    e, p, v = frames_of([enroll]), frames_of(proto), frames_of(ev)
    assert not (e & p) and not (e & v) and not (p & v)
    assert all(s.frames >= 34 for s in proto + ev)
    n = len(lengths)
    if n >= 2:  # the last floor(n/3) (>= 1) clips are the evaluation speech
        assert [s.clip for s in ev] == [x["id"] for x in entries[n - max(1, n // 3):]]
    else:
        assert ev[0].start == proto[0].stop and ev[0].stop == lengths[0]


def test_partition_cap_and_too_little_data():
    _, _, ev = partition(clips(450, 450, 450), max_eval_frames=60)
    assert sum(s.frames for s in ev) == 60
    with pytest.raises(UserError, match="enrollment needs 144"):
        partition(clips(100, 450))
    with pytest.raises(UserError, match="too little motion"):
        partition(clips(150, 450))  # nothing left for prototypes
    with pytest.raises(UserError, match="too little motion"):
        partition(clips(200))


def test_windows_of_concatenates_spans():
    w = windows_of([smooth_dirvec(54), smooth_dirvec(20), smooth_dirvec(34)], stride=10)
    assert w.shape == (3 + 1, 34, 126)
    assert windows_of([smooth_dirvec(20)]).shape == (0, 34, 126)


def test_config_validation_and_sweep_keys():
    assert EvalConfig().seeds == (0, 1, 2, 3, 4) and EvalConfig().sweep == (4.0, 5.0, 6.0, 7.0)
    for bad in (dict(seeds=()), dict(seeds=(1, 1)), dict(sampler="euler"), dict(steps=0), dict(primary="video"),
                dict(max_eval_seconds=1.0), dict(tts_sentences=0)):
        with pytest.raises(UserError):
            EvalConfig(**bad)
    assert [sweep_key(g) for g in (4, 5.0, 6.5)] == ["4", "5", "6.5"]


def test_sections():
    assert resolve_sections(None, EvalModels()) == ("main", "tts", "sweep", "robot")
    both = EvalModels(encoders={"tcn": "x"}, ablation={"lora": "y"})
    assert resolve_sections(None, both) == ("main", "tts", "sweep", "robot", "encoders", "ablation")
    assert resolve_sections("robot,main", EvalModels()) == ("main", "robot")
    with pytest.raises(UserError, match="unknown section"):
        resolve_sections("main,plots", EvalModels())
    with pytest.raises(UserError):
        resolve_sections("", EvalModels())


def test_models_dir_layout(tmp_path):
    for d in ("model", "prior", "fgd", "judge", "judge_robot", "encoder", "encoders/tcn", "ablation/frozen_ce",
              "ablation/lora/syn-t01"):
        (tmp_path / d).mkdir(parents=True)
        (tmp_path / d / "model.safetensors").write_bytes(b"")
    (tmp_path / "encoders" / "gru").mkdir()  # no checkpoint inside: not a run
    m = EvalModels.from_dir(tmp_path)
    assert m.model == tmp_path / "model" and m.robot_judge == tmp_path / "judge_robot"
    assert m.encoders == {"tcn": tmp_path / "encoders/tcn", "attention": tmp_path / "encoder"}
    assert m.ablation == {"frozen_ce": tmp_path / "ablation/frozen_ce", "lora": tmp_path / "ablation/lora"}
    with pytest.raises(UserError):
        EvalModels.from_dir(tmp_path / "nope")


class TinyAE(nn.Module):
    """Stand-in FGD encoder: model-space windows (B, 34, 126) -> (B, 16)."""

    def __init__(self, dim=16):
        super().__init__()
        self.conv = nn.Conv1d(126, dim, 3, padding=1)

    def encode(self, x):
        return self.conv(x.transpose(1, 2)).mean(-1)


def test_fgd_scorer_normalises_and_measures():
    torch.manual_seed(0)
    ae = TinyAE()
    s = FGDScorer(ae)
    a = np.stack([smooth_dirvec(34, seed=i) for i in range(40)])
    b = np.stack([smooth_dirvec(34, seed=100 + i, scale=0.6) for i in range(40)])
    z = s.latents(a)
    with torch.no_grad():
        ref = ae.encode(torch.from_numpy(a - MEAN_DIR_VEC)).numpy()
    assert z.shape == (40, 16) and np.allclose(z, ref, atol=1e-5)
    assert s.fgd(a, a) == pytest.approx(0.0, abs=1e-6)
    same = np.stack([smooth_dirvec(34, seed=200 + i) for i in range(40)])  # other draws, same distribution
    assert s.fgd(a, a[::-1]) == pytest.approx(0.0, abs=1e-6)  # order does not matter: the same set
    assert s.fgd(a, b) > 3 * s.fgd(a, same) > 0
    with pytest.raises(UserError):
        s.latents(a[:, :30])
    with pytest.raises(UserError, match="encode"):
        FGDScorer(nn.Linear(2, 2))


def test_judges_embed_unit_rows_in_their_space(tmp_path):
    cfg = build_config(overrides=SMALL)
    torch.manual_seed(0)
    human = Judge(build_style_encoder(cfg.style))
    e = human.embed(np.stack([smooth_dirvec(34, seed=i) for i in range(5)]))
    assert human.space == "human" and e.shape == (5, cfg.style.embed_dim)
    assert np.allclose(np.linalg.norm(e, axis=1), 1.0)
    robot = Judge(build_style_encoder(cfg.style, in_dim=8))
    assert robot.space == "robot" and robot.embed(np.zeros((3, 34, 8))).shape == (3, cfg.style.embed_dim)
    with pytest.raises(UserError):
        robot.embed(np.zeros((3, 34, 126)))
    with pytest.raises(UserError, match="space"):
        Judge(build_style_encoder(cfg.style), space="robot")
    # from an encoder run: a SpeakerClassifier checkpoint; its E_φ is the judge
    clf = SpeakerClassifier(build_style_encoder(cfg.style), 4)
    checkpoint.save(tmp_path / "j.safetensors", clf, kind="encoder", cfg=cfg, extra={"n_speakers": 4})
    j = Judge(tmp_path / "j.safetensors")
    w = np.stack([smooth_dirvec(34, seed=i) for i in range(3)])
    clf.eval()
    with torch.no_grad():
        mu = clf.encoder.encode(torch.from_numpy(w - MEAN_DIR_VEC)).mu.numpy()
    assert np.allclose(j.embed(w), mu / np.linalg.norm(mu, axis=1, keepdims=True), atol=1e-5)


def test_the_sweep_brackets_the_operating_point():
    from cospeech.eval.protocol import sweep_around
    assert sweep_around(3) == (2.0, 3.0, 4.0, 6.0)
    assert sweep_around(6) == (5.0, 6.0, 7.0, 12.0)
    assert sweep_around(1) == (1.0, 2.0)  # 0 is no style guidance at all: not a sweep point
    assert sweep_around(0.5) == (0.5, 1.0, 1.5)  # g_s - 1 < 0 dropped
    with pytest.raises(UserError, match="g_s > 0"):
        sweep_around(0)
