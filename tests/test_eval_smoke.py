"""End to end: the whole protocol on a tiny synthetic world with random-weight models (cospeech.eval).

Values mean nothing here (random networks); what is checked is that every
section runs, the data parts are disjoint, SRA values are fractions, every
list has one value per seed, and metrics.json has issue 6's shape.
"""

import copy
import json

import numpy as np
import pytest
import torch

from cospeech import checkpoint
from cospeech.config import build_config
from cospeech.data.world import WorldPreset, make_world
from cospeech.eval.protocol import EvalConfig, EvalModels
from cospeech.eval.report import write_report
from cospeech.eval.runner import run_evaluation
from cospeech.models.denoiser import build_denoiser
from cospeech.models.lora import apply_lora
from cospeech.models.style_encoder import SpeakerClassifier, build_style_encoder
from cospeech.models import build_personalized
from cospeech.models.motion_ae import build_motion_ae
from test_eval_protocol import SMALL
from test_eval_report import ISSUE_SHAPE, L, check_shape

PRESET = WorldPreset(name="evaltest", encoder_video=2, encoder_clips=1, encoder_seconds=5.0, prior_speakers=2,
                     prior_clips=1, prior_seconds=10.0, test_mocap=3, test_quest=3, test_clips=3, test_seconds=15.0,
                     val_mocap=0, val_quest=0)
FAST = dict(steps=2, sweep=(5.0, 6.0), tts_voices=("en-us+m3", "en-us+f3"), tts_sentences=1, max_eval_seconds=4.0)


pytestmark = pytest.mark.usefixtures("one_thread")  # see conftest.one_thread


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    path = tmp_path_factory.mktemp("evalworld") / "world"
    make_world(path, preset=PRESET, seed=3, workers=1, progress=False)
    return path


def _personalized(cfg, seed, prior=None):
    torch.manual_seed(seed)
    m = build_personalized(cfg)
    if prior is not None:
        m.denoiser.prior.load_state_dict(prior.state_dict())
    with torch.no_grad():
        for p in m.denoiser.adapter.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return m


@pytest.fixture(scope="module")
def runs(tmp_path_factory, world):
    """Random-weight runs of every kind the protocol takes, in the models-dir layout."""
    root = tmp_path_factory.mktemp("evalruns")
    cfg = build_config(overrides=SMALL)

    def save(name, model, kind, c=cfg, **extra):
        (root / name).mkdir(parents=True)
        checkpoint.save(root / name / "model.safetensors", model, kind=kind, cfg=c, extra=extra)

    ours = _personalized(cfg, 0)
    save("model", ours, "personalized")
    save("prior", ours.denoiser.prior, "prior")
    torch.manual_seed(1)
    ae = build_motion_ae({"latent": 16, "enc_channels": [8, 8, 8], "dec_channels": [8, 8], "hidden": 32})
    save("fgd", ae, "fgd", ae=ae.arch())
    save("judge", SpeakerClassifier(build_style_encoder(cfg.style), 5), "judge", space="human", n_speakers=5)
    save("judge_robot", SpeakerClassifier(build_style_encoder(cfg.style, in_dim=8), 5), "judge", space="robot",
         n_speakers=5, mean=[0.1] * 8)
    for kind in ("tcn", "gru", "attention"):
        c = build_config(overrides=SMALL + [f"style.kind={kind}"])
        save(f"encoders/{kind}", SpeakerClassifier(build_style_encoder(c.style), 5), "encoder", c, n_speakers=5)
    save("ablation/frozen_ce", _personalized(cfg, 2, ours.denoiser.prior), "personalized")
    vcfg = build_config(overrides=SMALL + ["style.variational=true"])
    save("ablation/vae_scratch", _personalized(vcfg, 3, ours.denoiser.prior), "personalized", vcfg)
    save("ablation/det_scratch", _personalized(cfg, 4, ours.denoiser.prior), "personalized")
    from cospeech.data.corpus import Corpus
    for k, sp in enumerate(Corpus(world).speakers(split="test", domain="mocap")):
        den = build_denoiser(cfg)
        den.load_state_dict(ours.denoiser.prior.state_dict())
        lora = apply_lora(den, 2)
        with torch.no_grad():
            for n, p in lora.named_parameters():
                if "lora_b" in n.lower():
                    p.add_(0.05 * torch.randn_like(p))
        save(f"ablation/lora/{sp}", lora, "lora", rank=2)
    return root


@pytest.fixture(scope="module")
def metrics(world, runs):
    msgs = []
    m = run_evaluation(EvalModels.from_dir(runs), world, seeds=2, config=EvalConfig(**FAST),
                       only="main,tts,sweep,robot,encoders,ablation", log=msgs.append)
    m["_log"] = msgs
    return m


def test_every_section_has_the_issue_shape(metrics):
    shape = copy.deepcopy(ISSUE_SHAPE)
    shape["sweep"] = {d: {g: {"sra": L, "fgd": L} for g in ("5", "6")} for d in ("mocap", "quest")}
    check_shape(metrics, shape, seeds=2)
    assert metrics["main"]["mocap"]["chance"] == pytest.approx(1 / 3)
    assert metrics["robot"]["chance"] == pytest.approx(1 / 3)
    assert metrics["main"]["tts"]["voices"] == list(FAST["tts_voices"])
    assert set(metrics["encoders"]) == {"tcn", "gru", "attention"}
    assert metrics["sweep"]["mocap"]["6"] == metrics["main"]["mocap"]["ours"]  # g_s = 6 is ours
    assert metrics["ablation"]["ours"] == metrics["main"]["mocap"]["ours"]
    assert len(metrics["sweep_prior"]["quest"]["fgd"]) == 2
    for cond in ("prior", "wrong", "ours"):
        assert all(f >= 0 for f in metrics["main"]["quest"][cond]["fgd"])
    c = metrics["main"]["mocap"]["ceiling"]["sra"]
    assert c[0] == c[1]  # real motion has no generation noise
    st = metrics["stats"]
    assert st["ours"]["latency_s_per_window"] > 0 and all(st[k]["jerk"] > 0 for k in ("real", "prior", "ours"))
    # how the speech drives the arms, for every condition (the metric's values: tests/test_curves.py)
    assert all(np.isfinite(st[k]["speech_r"]) for k in ("real", "prior", "ours"))
    assert any("encoder selection" in msg for msg in metrics["_log"])


def test_config_records_models_split_and_derangement(metrics):
    conf = metrics["config"]
    assert conf["seeds"] == [0, 1] and conf["steps"] == 2 and conf["g_s"] == 6.0 and conf["g_a"] == 1.15
    assert conf["models"]["prior"]["matches_model"] is True
    assert conf["models"]["judge"]["fingerprint"].startswith("sha256:")
    assert set(conf["models"]["ablation"]["lora"]) == set(metrics["test_sets"]["mocap"])
    for d, ts in metrics["test_sets"].items():
        owner = conf["derangement"][d]["owner_of"]
        assert set(owner) == set(ts) and all(owner[a] != a for a in owner)
        for who, parts in ts.items():
            spans = [parts["enroll"]] + parts["prototype"] + parts["evaluation"]
            frames = [(c, f) for c, a, b in spans for f in range(a, b)]
            assert len(frames) == len(set(frames)), f"{who}: parts overlap"
            assert sum(b - a for _, a, b in parts["evaluation"]) <= 60  # max_eval_seconds = 4
            assert parts["evaluation_windows"] >= 1 and parts["prototype_windows"] >= 1
    assert metrics["version"]


def test_report_from_a_real_run(metrics, tmp_path):
    m = {k: v for k, v in metrics.items() if k != "_log"}
    out = write_report(m, tmp_path / "report")
    back = json.loads((out / "metrics.json").read_text())
    assert back["main"]["mocap"]["ours"]["sra"] == m["main"]["mocap"]["ours"]["sra"]
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 3
    md = (out / "report.md").read_text()
    assert "Per-user LoRA" in md and "Joint VAE, scratch" in md and "attention" in md


def test_in_memory_models_and_a_single_test_set(world, runs):
    """The Python API takes loaded modules too; --only robot generates only the primary set."""
    from cospeech.eval.scorers import Judge
    judge = Judge(runs / "judge_robot")
    model, _ = checkpoint.load(runs / "model")
    m = run_evaluation(EvalModels(model=model, robot_judge=judge), world, seeds=[7], only=["robot"],
                       config=EvalConfig(**FAST))
    assert set(m) >= {"robot", "config", "version"} and "main" not in m and "sweep" not in m
    assert m["config"]["seeds"] == [7] and m["config"]["models"]["prior"]["source"].startswith("the frozen prior")
    from test_eval_report import _count
    n = sum(p["evaluation_windows"] for p in m["test_sets"][m["config"]["primary"]].values())
    for c in ("prior", "ours", "wrong"):  # every robot-space rate is a whole number of the judged windows
        assert [_count(x, n) for x in m["robot"][c]["sra"]]
    assert np.isfinite(m["robot"]["wrong"]["owner"][0])


def test_encoders_and_lora_ablation_need_no_personalized_model(world, runs):
    m = run_evaluation(EvalModels(encoders={"tcn": runs / "encoders/tcn", "gru": runs / "encoders/gru"},
                                  ablation={"lora": runs / "ablation/lora"}, judge=runs / "judge", fgd=runs / "fgd"),
                       world, seeds=2, only="encoders,ablation", config=EvalConfig(**FAST))
    assert list(m["ablation"]) == ["lora"] and len(m["ablation"]["lora"]["fgd"]) == 2
    assert set(m["encoders"]) == {"tcn", "gru"}
    # the table's number is the primary set's identification rate of the detail, per encoder
    assert all(m["encoders"][n] == m["encoders_detail"][n][m["config"]["primary"]] for n in ("tcn", "gru"))
    assert set(m["encoders_detail"]["gru"]) == {"mocap", "quest", "chance"}
    assert m["config"]["models"]["model"] is None
