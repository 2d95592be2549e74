"""Choosing g_s on held-out identities: who is held out, the rule, the tuned run, the CLI."""
import json

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

import cospeech.cli
from cospeech import checkpoint, skeleton
from cospeech.data import Corpus, CorpusWriter
from cospeech.data.holdout import validation_speakers
from cospeech.errors import UserError
from cospeech.eval.metrics import speech_motion_coupling
from cospeech.eval.operating_point import (at_human_scale, choose, choose_across, choose_pair, follows_speech,
                                          score_of, under_jitter_ceiling, validation_people, validation_set)
from cospeech.skeleton import ARM_COLUMNS

TINY = ["denoiser.width=32", "denoiser.depth=1", "denoiser.heads=2", "denoiser.ff_mult=2", "audio.channels=8",
        "audio.out_dim=8", "style.hidden=16", "style.mid=16", "style.heads=2", "style.embed_dim=16",
        "adapter.hidden=16", "train.batch_size=16"]
SETS = [a for s in TINY for a in ("--set", s)]


class FakeCorpus:
    def __init__(self, entries):
        self.entries = entries

    def select(self, split=None, **_):
        return [e for e in self.entries if split is None or e["split"] == split]


def _entries(spec):
    """spec: [(speaker, domain, [n_frames, ...])] -> encoder-split entries."""
    return [{"speaker": s, "domain": d, "split": "encoder", "n_frames": n} for s, d, frames in spec for n in frames]


def test_validation_speakers_balanced_capped_deterministic_and_eligible():
    spec = [(f"m{i}", "mocap", [150, 150]) for i in range(4)] + [(f"v{i:02d}", "video", [150, 150])
                                                                  for i in range(20)]
    spec += [("short", "mocap", [100, 150]), ("single", "video", [300])]  # not eligible
    c = FakeCorpus(_entries(spec))
    got = validation_speakers(c, 6)
    assert got == validation_speakers(c, 6) == sorted(got) and len(got) == 6
    assert sum(s.startswith("m") for s in got) == 2  # mocap capped at half of its 4 eligible identities
    assert "short" not in got and "single" not in got
    assert validation_speakers(c, 2) == ["m2", "v10"]  # domains take turns; evenly spaced within a domain
    assert validation_speakers(c, 0) == []
    assert len(validation_speakers(c, 12)) == 12  # 2 mocap + 10 video: every cap reached
    with pytest.raises(UserError, match="12 identities to spare"):
        validation_speakers(c, 13)
    with pytest.raises(UserError, match=">= 0"):
        validation_speakers(c, -1)


def _curve(points, prior_fgd=10.0, robot=True):
    def row(sra, rsra, fgd):
        r = {"sra": [sra, sra], "fgd": [fgd, fgd]}
        if robot:
            r["robot_sra"] = [rsra, rsra]
        return r
    return {"chance": 0.1, "prior": row(0.1, 0.1, prior_fgd), "points": {k: row(*v) for k, v in points.items()}}


def test_choose_follows_the_rule():
    # highest mean(human, robot) SRA among the points at or below the prior's FGD
    c = _curve({"2": (0.6, 0.5, 9.0), "4": (0.8, 0.4, 9.5), "6": (0.9, 0.6, 10.5)})
    assert choose(c) == 4.0 and score_of(c["points"]["4"]) == pytest.approx(0.6)
    # a tie goes to the smaller g_s
    assert choose(_curve({"3": (0.6, 0.4, 9.0), "1": (0.5, 0.5, 9.0)})) == 1.0
    # without a robot judge: human SRA alone
    assert choose(_curve({"2": (0.6, 0.0, 9.0), "4": (0.7, 0.0, 9.0)}, robot=False)) == 4.0
    # nothing keeps the prior's FGD: the lowest FGD
    assert choose(_curve({"2": (0.6, 0.5, 12.0), "4": (0.8, 0.4, 11.0)})) == 4.0
    with pytest.raises(UserError):
        choose({"chance": 0.5, "prior": {"sra": [0], "fgd": [1]}, "points": {}})


def _scaled(curve, scale, g_a=1.0):
    """``curve`` with each point's arm amplitude and speed set to ``scale[g]`` × real's."""
    curve = {**curve, "g_a": g_a, "real": {"arm_amplitude": 0.1, "speed": 0.5}}
    for g, row in curve["points"].items():
        row["arm_amplitude"], row["speed"] = [0.1 * scale[g][0]] * 2, [0.5 * scale[g][1]] * 2
    return curve


def test_the_human_scale_bound_excludes_shrunken_points():
    pts = {"2": (0.6, 0.5, 9.0), "4": (0.8, 0.4, 9.5)}
    scale = {"2": (0.9, 1.1), "4": (0.5, 0.9)}  # g_s = 4 wins on SRA but moves half as much as real
    assert choose(_scaled(_curve(pts), scale)) == 4.0  # the paper's rule does not see it
    assert choose(_scaled(_curve(pts), scale), scale_tolerance=0.25) == 2.0
    assert choose(_scaled(_curve(pts), scale), scale_tolerance=0.6) == 4.0  # 0.5x is within +-60 %
    # the bound is two-sided: moving 1.3x real is out at +-25 %
    assert not at_human_scale({"arm_amplitude": [0.13], "speed": [0.5]}, {"arm_amplitude": 0.1, "speed": 0.5}, 0.25)
    assert at_human_scale({"arm_amplitude": [0.12], "speed": [0.4]}, {"arm_amplitude": 0.1, "speed": 0.5}, 0.25)
    # no point at human scale: the paper's rule unchanged
    assert choose(_scaled(_curve(pts), {"2": (0.1, 1), "4": (0.2, 1)}), scale_tolerance=0.25) == 4.0
    with pytest.raises(UserError, match="tolerance"):
        choose(_scaled(_curve(pts), scale), scale_tolerance=0.0)


def test_the_coupling_floor_excludes_points_that_lose_the_speech():
    pts = {"3": (0.6, 0.4, 9.0), "5": (0.7, 0.5, 9.2)}
    c = _scaled(_curve(pts), {"3": (1.0, 1.0), "5": (0.9, 1.1)})
    c["real"]["speech_r"] = 0.4
    c["points"]["3"]["speech_r"], c["points"]["5"]["speech_r"] = [0.3, 0.32], [0.18, 0.22]  # 0.78x, 0.5x real
    assert choose(c, scale_tolerance=0.25) == 5.0  # g_s = 5 wins on SRA, at human scale
    assert choose(c, scale_tolerance=0.25, coupling_floor=0.7) == 3.0  # ... but it keeps half the coupling
    assert choose(c, coupling_floor=0.5) == 5.0  # 0.5x is at the floor
    assert follows_speech({"speech_r": [0.27, 0.29]}, {"speech_r": 0.4}, 0.7) and \
        not follows_speech({"speech_r": [0.27, 0.28]}, {"speech_r": 0.4}, 0.7)
    # no point follows the speech well enough: the rule without the floor
    assert choose(c, scale_tolerance=0.25, coupling_floor=0.9) == 5.0
    # the floor comes after the human-scale bound: a coupled point out of scale is not chosen
    c["points"]["3"]["arm_amplitude"] = [0.05, 0.05]
    assert choose(c, scale_tolerance=0.25, coupling_floor=0.7) == 5.0
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(UserError, match="coupling floor"):
            choose(c, coupling_floor=bad)


def test_the_jitter_ceiling_excludes_points_that_add_jitter():
    pts = {"3": (0.6, 0.4, 9.0), "4": (0.7, 0.5, 9.2)}
    c = _scaled(_curve(pts), {"3": (1.0, 1.0), "4": (1.0, 1.0)})
    c["real"]["speech_r"], c["real"]["jitter"] = 0.4, 0.02
    c["points"]["3"]["speech_r"] = c["points"]["4"]["speech_r"] = [0.4, 0.4]
    c["points"]["3"]["jitter"], c["points"]["4"]["jitter"] = [0.035, 0.037], [0.040, 0.043]  # 1.8x, 2.08x real
    assert choose(c, scale_tolerance=0.25, coupling_floor=0.7) == 4.0  # g_s 4 wins on SRA, meets both bounds
    assert choose(c, scale_tolerance=0.25, coupling_floor=0.7, jitter_ceiling=2.0) == 3.0  # ... at 2.08x jitter
    assert choose(c, jitter_ceiling=2.2) == 4.0
    assert under_jitter_ceiling({"jitter": [0.04]}, {"jitter": 0.02}, 2.0)  # at the ceiling is under it
    assert not under_jitter_ceiling({"jitter": [0.04, 0.0402]}, {"jitter": 0.02}, 2.0)
    # no point is under it: the rule without the ceiling
    assert choose(c, jitter_ceiling=1.5) == 4.0
    # the ceiling comes after the coupling floor: a smooth point that loses the speech is not chosen
    c["points"]["3"]["speech_r"] = [0.1, 0.1]
    assert choose(c, coupling_floor=0.7, jitter_ceiling=2.0) == 4.0
    # across worlds: a point over the ceiling in one world of two loses to one under it in both
    calm = {1.0: {**c, "points": {g: {**r, "jitter": [0.02, 0.02]} for g, r in c["points"].items()}}}
    assert choose_across([calm, {1.0: c}], jitter_ceiling=2.0) == (1.0, 3.0)
    assert choose_across([calm, calm], jitter_ceiling=2.0) == (1.0, 4.0)
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(UserError, match="jitter ceiling"):
            choose(c, jitter_ceiling=bad)
    old = {**c, "real": {k: v for k, v in c["real"].items() if k != "jitter"}}  # a curve recorded before session 23
    with pytest.raises(UserError, match="record no jitter"):
        choose(old, jitter_ceiling=2.0)
    assert choose(old) == choose(c)  # ... is still chosen from without the ceiling


def test_choose_pair_picks_audio_and_style_guidance_together():
    low = _scaled(_curve({"2": (0.6, 0.6, 9.0), "4": (0.9, 0.7, 9.0)}), {"2": (0.6, 0.6), "4": (0.5, 0.5)}, 1.0)
    high = _scaled(_curve({"2": (0.5, 0.5, 7.5), "4": (0.7, 0.7, 9.0)}, prior_fgd=8.0),
                   {"2": (1.0, 1.0), "4": (0.9, 1.1)}, 3.0)
    curves = {1.0: low, 3.0: high}
    assert choose_pair(curves) == (1.0, 4.0)  # best SRA anywhere (FGD kept against each g_a's own prior)
    # high's g_s = 4 breaks its own prior's FGD (9.0 > 8.0): only g_s = 2 of g_a = 3 is eligible and in scale
    assert choose_pair(curves, scale_tolerance=0.25) == (3.0, 2.0)
    # ties: the smaller g_s, then the smaller g_a
    same = {a: _scaled(_curve({"2": (0.6, 0.6, 9.0)}), {"2": (1.0, 1.0)}, a) for a in (2.0, 1.0)}
    assert choose_pair(same) == (1.0, 2.0)


def _world(sra, coupling, fgd=(9.0, 9.0)):
    """One corpus's ``{g_a: curve}`` over g_s 3 and 5, at human scale, with speech r ``coupling`` x real's."""
    c = _scaled(_curve({"3": (sra[0], sra[0], fgd[0]), "5": (sra[1], sra[1], fgd[1])}),
                {"3": (1.0, 1.0), "5": (1.0, 1.0)}, 3.0)
    c["real"]["speech_r"] = 0.4
    for g, k in zip(("3", "5"), coupling):
        c["points"][g]["speech_r"] = [0.4 * k] * 2
    return {3.0: c}


def test_choose_across_worlds_needs_every_world_and_scores_the_mean():
    flat = _world((0.5, 0.7), (1.0, 1.0))  # one world: g_s 5 wins and keeps the coupling
    lossy = _world((0.6, 0.62), (0.9, 0.5))  # another: g_s 5 loses half of it
    assert choose_across([flat], coupling_floor=0.7) == choose_pair(flat, coupling_floor=0.7) == (3.0, 5.0)
    assert choose_across([flat, lossy]) == (3.0, 5.0)  # mean SRA 0.66 against 0.55
    assert choose_across([flat, lossy], coupling_floor=0.7) == (3.0, 3.0)  # g_s 5 fails the floor in one world
    assert choose_across([lossy, flat], coupling_floor=0.7) == (3.0, 3.0)  # the order of the worlds is moot
    # a floor no point passes in any world is moot, as with one world
    assert choose_across([_world((0.5, 0.7), (0.5, 0.5)), _world((0.6, 0.62), (0.5, 0.5))],
                         coupling_floor=0.7) == (3.0, 5.0)
    # a floor no point passes in every world keeps the points passing it in the most worlds: g_s 3 passes
    # in two of three (g_s 5 in one), though g_s 5 has the best mean SRA
    worlds3 = [flat, lossy, _world((0.6, 0.62), (0.5, 0.5))]
    assert choose_across(worlds3) == (3.0, 5.0)
    assert choose_across(worlds3, coupling_floor=0.7) == (3.0, 3.0)
    # ... and a tie in that count goes to the score
    assert choose_across([flat, _world((0.6, 0.62), (0.5, 0.5))], coupling_floor=0.7) == (3.0, 5.0)
    # the FGD must stay at or below the prior's in every world
    assert choose_across([flat, _world((0.6, 0.62), (1, 1), fgd=(9.0, 10.5))]) == (3.0, 3.0)
    # nothing keeps it anywhere: the lowest mean FGD
    assert choose_across([_world((0.5, 0.7), (1, 1), fgd=(11.0, 12.0)),
                          _world((0.5, 0.7), (1, 1), fgd=(13.0, 10.5))]) == (3.0, 5.0)
    with pytest.raises(UserError, match="different"):
        choose_across([flat, {1.0: flat[3.0]}])
    with pytest.raises(UserError, match="no validation corpus"):
        choose_across([])


def _clip(T, who, take):
    rng = np.random.default_rng([who, take])
    noise = gaussian_filter1d(rng.normal(0, 1, (T + 40, 126)), 2.0 + who % 3, axis=0)[20:20 + T]
    dirvec = skeleton.normalize_vectors(skeleton.MEAN_DIR_VEC[None] + (0.15 + 0.1 * (who % 4)) * noise / noise.std())
    n = round(T / 15 * 16000)
    audio = 0.2 * np.sin(np.arange(n) * 2 * np.pi * (110 + 30 * who) / 16000) * rng.uniform(0.2, 1, n)
    return dirvec.astype(np.float32), audio.astype(np.float32)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A corpus (prior: 2 speakers; encoder: 3 mocap + 6 video, 2 x 150 frames), a tiny prior, a CE
    encoder, refinement with 4 held-out identities, an FGD scorer and both judges."""
    root = tmp_path_factory.mktemp("op")
    data = root / "corpus"
    with CorpusWriter(data) as w:
        for k in range(2):
            for take in range(2):
                d, a = _clip(180, k, take)
                w.add(speaker=f"p{k}", domain="mocap", split="prior", dirvec=d, audio=a)
        for k, dom in enumerate(["mocap"] * 3 + ["video"] * 6):
            for take in range(2):
                d, a = _clip(150, 10 + k, take)
                w.add(speaker=f"{dom[0]}{k}", domain=dom, split="encoder", dirvec=d, audio=a)
    def train(name, *argv):
        assert cospeech.cli.main(["train", *argv, "--data", str(data), "--out", str(root / name), *SETS,
                                  "--quiet"]) == 0
        return root / name
    out = {"data": data, "root": root}
    out["prior"] = train("prior", "prior", "--epochs", "1")
    out["encoder"] = train("encoder", "encoder", "--epochs", "1")
    out["refined"] = train("refined", "refine", "--prior", str(out["prior"]), "--encoder", str(out["encoder"]),
                           "--epochs", "1", "--set", "refine.val_speakers=4")
    out["plain"] = train("plain", "refine", "--prior", str(out["prior"]), "--encoder", str(out["encoder"]),
                         "--epochs", "1")
    out["fgd"] = train("fgd", "fgd", "--epochs", "1")
    out["judge"] = train("judge", "judge", "--space", "human", "--epochs", "1")
    out["judge_robot"] = train("judge_robot", "judge", "--space", "robot", "--epochs", "1")
    return out


def test_refine_leaves_the_validation_identities_out(runs):
    info = checkpoint.read_info(runs["refined"])
    held = info.extra["val_speakers"]
    assert held == validation_speakers(Corpus(runs["data"]), 4) and len(held) == 4
    assert sum(s.startswith("m") for s in held) == 1  # mocap: 3 eligible, at most 1 spared
    plain = checkpoint.read_info(runs["plain"])
    assert plain.extra["val_speakers"] == [] and info.extra["windows"] < plain.extra["windows"]
    ts = validation_set(Corpus(runs["data"]), held)
    for p in ts.people:  # enrollment = 144 frames of the first clip; evaluation = the other clip
        assert p.enroll.shape == (144, 126) and p.eval_spans[0].clip != p.enroll_span.clip
        assert {s.clip for s in p.proto_spans}.isdisjoint({s.clip for s in p.eval_spans})
        assert len(p.eval_audio[0]) == int(np.ceil(150 * 16000 / 15))


def _tune(runs, out, *extra):
    return cospeech.cli.main(["tune-guidance", "--model", str(runs["refined"]), "--data", str(runs["data"]),
                              "--fgd", str(runs["fgd"]), "--judge", str(runs["judge"]), "--robot-judge",
                              str(runs["judge_robot"]), "--out", str(out), "--steps", "2", "--seeds", "1", *extra])


def test_tune_guidance_writes_the_run_with_the_chosen_g_s(runs, capsys):
    out = runs["root"] / "tuned"
    assert _tune(runs, out, "--grid", "2,5") == 0
    io = capsys.readouterr()
    assert "g_s = " in io.out and "g_s=5:" in io.err  # result line; progress per g_s
    rec = json.loads((out / "guidance.json").read_text())
    # the package's default sampler (SDE-DPM-Solver++) with the steps given
    assert {k: rec["settings"][k] for k in ("sampler", "steps", "eta")} == {"sampler": "dpm_solver_pp_sde", "steps": 2,
                                                                             "eta": 0.0}
    info, src = checkpoint.read_info(out), checkpoint.read_info(runs["refined"])
    assert rec["g_s"] in (2.0, 5.0) and info.config.diffusion.g_s == rec["g_s"] and rec["previous_g_s"] == 6.0
    assert rec["g_s"] == choose(rec["curve"]) and set(rec["curve"]["points"]) == {"2", "5"}
    # SRA (human and robot space) = hits / judged windows of the validation people: whole numbers of them
    people = validation_people(Corpus(runs["data"]), src.extra.get("val_speakers") or []).people
    n = sum(len(p.eval_windows()) for p in people)
    assert [p.name for p in people] == rec["speakers"] and rec["curve"]["chance"] == 1 / len(people)
    for row in (rec["curve"]["prior"], *rec["curve"]["points"].values()):
        assert set(row) == {"sra", "robot_sra", "fgd", "arm_amplitude", "speed", "jitter", "speech_r"}
        hits = np.array(row["sra"] + row["robot_sra"]) * n
        assert np.allclose(hits, np.round(hits), atol=1e-6) and hits.max() <= n, (row, n)
    real = speech_motion_coupling([m for p in people for m in p.eval_motion], [a for p in people for a in p.eval_audio],
                                  ARM_COLUMNS)["r"]
    assert rec["curve"]["real"]["speech_r"] == pytest.approx(real)  # the real motion's coupling, as measured
    from cospeech.eval.metrics import jitter_share
    assert rec["curve"]["real"]["jitter"] == pytest.approx(np.mean([jitter_share(m) for p in people
                                                                    for m in p.eval_motion]))  # recorded, not a bound
    assert info.fingerprint == src.fingerprint and info.extra["operating_point"]["speakers"] == rec["speakers"]
    assert json.loads((out / "config.json").read_text())["diffusion"]["g_s"] == rec["g_s"]
    assert (out / "guidance.png").stat().st_size > 5000
    model, _ = checkpoint.load(out)  # rebuilds with no flags
    src_model, _ = checkpoint.load(runs["refined"])
    for (k, a), (_, b) in zip(model.state_dict().items(), src_model.state_dict().items()):
        assert np.array_equal(a.numpy(), b.numpy()), k
    # a second tuning replaces the run whole; no temp directories stay behind
    assert _tune(runs, out, "--grid", "3", "--quiet") == 0
    assert checkpoint.read_info(out).config.diffusion.g_s == 3.0
    assert sorted(p.name for p in runs["root"].iterdir() if p.name.startswith(".")) == []


def test_tune_guidance_chooses_g_a_with_g_s(runs, capsys):
    from cospeech.eval.operating_point import choose_pair
    out = runs["root"] / "tuned_ga"
    assert _tune(runs, out, "--grid", "2", "--g-a-grid", "1,3", "--scale-tolerance", "0.5",
                 "--jitter-ceiling", "2") == 0
    assert "g_a=3 g_s=2:" in capsys.readouterr().err  # progress per pair
    rec = json.loads((out / "guidance.json").read_text())
    curves = {rec["g_a"]: rec["curve"], **{float(a): c for a, c in rec["other_curves"].items()}}
    assert set(curves) == {1.0, 3.0} and rec["previous_g_a"] == 1.15
    assert rec["settings"]["jitter_ceiling"] == 2.0 and rec["settings"]["coupling_floor"] is None
    assert (rec["g_a"], rec["g_s"]) == choose_pair(curves, scale_tolerance=0.5, jitter_ceiling=2.0)
    cfg = checkpoint.read_info(out).config.diffusion
    assert (cfg.g_a, cfg.g_s) == (rec["g_a"], rec["g_s"])
    # the prior point of each g_a is generated at that g_a: different audio guidance, different motion
    assert curves[1.0]["prior"]["speed"] != curves[3.0]["prior"]["speed"]


def test_tune_guidance_chooses_under_a_low_pass_guidance_and_writes_it(runs, capsys):
    """--guidance-lowpass: the curve is measured with that σ (other motion than without) and the tuned
    run generates with it (its config)."""
    out, plain = runs["root"] / "tuned_lp", runs["root"] / "tuned_plain"
    assert _tune(runs, out, "--grid", "4", "--guidance-lowpass", "1.5", "--quiet") == 0
    assert _tune(runs, plain, "--grid", "4", "--quiet") == 0
    rec, ref = (json.loads((d / "guidance.json").read_text()) for d in (out, plain))
    assert rec["settings"]["guidance_lowpass"] == 1.5 and ref["settings"]["guidance_lowpass"] == 0.0
    assert checkpoint.read_info(out).config.diffusion.guidance_lowpass == 1.5
    assert checkpoint.read_info(plain).config.diffusion.guidance_lowpass == 0.0
    assert rec["curve"]["points"]["4"]["speed"] != ref["curve"]["points"]["4"]["speed"]
    assert rec["curve"]["real"] == ref["curve"]["real"]  # the real motion is never filtered
    assert _tune(runs, runs["root"] / "bad_lp", "--grid", "4", "--guidance-lowpass", "-1") == 2
    assert "--guidance-lowpass must be a σ in frames" in capsys.readouterr().err


@pytest.mark.parametrize("extra, msg", [
    (["--g-a-grid", "1,1"], "distinct and >= 0"),
    (["--scale-tolerance", "0"], "> 0"),
    (["--grid", "0,2"], "distinct and > 0"),
    (["--grid", "2,2"], "distinct and > 0"),
    (["--grid", "x"], "--grid"),
    (["--seeds", "0"], ">= 1"),
    (["--coupling-floor", "0"], "--coupling-floor must be > 0"),
    (["--jitter-ceiling", "-2"], "--jitter-ceiling must be > 0"),
    (["--sampler", "ddim", "--eta", "-1"], ">= 0"),
    (["--eta", "1"], "--eta goes with --sampler ddim"),
    (["--sampler", "ddpm", "--eta", "1"], "goes with the ddim sampler"),
])
def test_tune_guidance_bad_options_exit_2(runs, tmp_path, capsys, extra, msg):
    assert _tune(runs, tmp_path / "t", *extra) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1 and not (tmp_path / "t").exists()


def test_tune_guidance_needs_held_out_identities(runs, tmp_path, capsys):
    rc = cospeech.cli.main(["tune-guidance", "--model", str(runs["plain"]), "--data", str(runs["data"]),
                            "--fgd", str(runs["fgd"]), "--judge", str(runs["judge"]), "--out", str(tmp_path / "t")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "refine.val_speakers" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "t").exists()
    rc = cospeech.cli.main(["tune-guidance", "--model", str(runs["prior"]), "--data", str(runs["data"]),
                            "--fgd", str(runs["fgd"]), "--judge", str(runs["judge"]), "--out", str(tmp_path / "t")])
    assert rc == 2 and "personalized" in capsys.readouterr().err


def test_refine_rejects_too_many_held_out_identities(runs, tmp_path, capsys):
    rc = cospeech.cli.main(["train", "refine", "--prior", str(runs["prior"]), "--encoder", str(runs["encoder"]),
                            "--data", str(runs["data"]), "--out", str(tmp_path / "r"), *SETS, "--epochs", "1",
                            "--set", "refine.val_speakers=9", "--quiet"])
    assert rc == 2 and "identities to spare" in capsys.readouterr().err


def test_tune_guidance_uses_the_val_people_and_never_reads_the_test_split(runs, tmp_path, splits_read, capsys):
    """A corpus with a ``val`` split: g_s is chosen on its mocap people (not on the run's held-out
    identities), and no read of the corpus asks for the ``test`` split."""
    import shutil
    data = tmp_path / "corpus"
    shutil.copytree(runs["data"], data)
    with CorpusWriter(data, append=True) as w:
        for split, base in (("val", 40), ("test", 60)):
            for k in range(3):
                for take in range(2):
                    d, a = _clip(180, base + k, take)
                    w.add(speaker=f"{split}{k}", domain="mocap", split=split, dirvec=d, audio=a)
    out = tmp_path / "tuned"
    rc = cospeech.cli.main(["tune-guidance", "--model", str(runs["refined"]), "--data", str(data),
                            "--fgd", str(runs["fgd"]), "--judge", str(runs["judge"]), "--out", str(out),
                            "--steps", "2", "--seeds", "1", "--grid", "2", "--quiet"])
    assert rc == 0
    assert json.loads((out / "guidance.json").read_text())["speakers"] == ["val0", "val1", "val2"]
    assert "val" in splits_read and "test" not in splits_read and None not in splits_read
    # another world's val people join the choice: every point scored on both, the choice over both
    other = tmp_path / "other"
    with CorpusWriter(other) as w:
        for split, base in (("val", 70), ("test", 80)):
            for k in range(2):
                for take in range(2):
                    d, a = _clip(180, base + k, take)
                    w.add(speaker=f"o{split}{k}", domain="mocap", split=split, dirvec=d, audio=a)
    splits_read.clear()
    rc = cospeech.cli.main(["tune-guidance", "--model", str(runs["refined"]), "--data", str(data), "--also-data",
                            str(other), "--fgd", str(runs["fgd"]), "--judge", str(runs["judge"]), "--out", str(out),
                            "--steps", "2", "--seeds", "1", "--grid", "2,6", "--quiet"])
    assert rc == 0 and "test" not in splits_read
    rec = json.loads((out / "guidance.json").read_text())
    world = rec["worlds"][str(other)]
    assert rec["speakers"] == ["val0", "val1", "val2"] and world["speakers"] == ["oval0", "oval1"]
    g_a = rec["settings"]["g_a"]
    theirs = world["curves"][f"{g_a:g}"]
    assert rec["settings"]["also_data"] == [str(other)] and theirs["chance"] == 0.5
    assert (g_a, rec["g_s"]) == choose_across([{g_a: rec["curve"]}, {g_a: theirs}])
    assert theirs["points"]["2"]["fgd"] != rec["curve"]["points"]["2"]["fgd"]
    # a corpus without val people, or one named twice, is a one-line error
    for bad, msg in ((runs["data"], "needs >= 2 'mocap' people"), (data, "already in the choice"),
                     (tmp_path / "nope", "no such corpus")):
        rc = cospeech.cli.main(["tune-guidance", "--model", str(runs["refined"]), "--data", str(data),
                                "--also-data", str(bad), "--fgd", str(runs["fgd"]), "--judge", str(runs["judge"]),
                                "--out", str(tmp_path / "t2"), "--steps", "2", "--seeds", "1", "--grid", "2"])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and msg in err and len(err.splitlines()) == 1 and not (tmp_path / "t2").exists(), err


def test_tune_guidance_takes_the_shipped_evaluators_by_name(tmp_path, capsys):
    """--fgd/--judge/--robot-judge accept a shipped model's name; anything else that is not a path is refused."""
    argv = ["tune-guidance", "--model", "model", "--data", str(tmp_path / "no_corpus"), "--out", str(tmp_path / "t")]
    assert cospeech.cli.main([*argv, "--fgd", "fgd", "--judge", "judge", "--robot-judge", "judge_robot"]) == 2
    assert "--data: no such corpus directory" in capsys.readouterr().err  # every name resolved
    assert cospeech.cli.main([*argv, "--fgd", "fgd", "--judge", "no_such_judge"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--judge: no such run or checkpoint: no_such_judge" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "t").exists()
