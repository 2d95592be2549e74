"""Matched smoothing (cospeech.generation.smoothing): the window jitter estimate, the choice of σ per
window, the loader's defaults, the style's enrolled jitter (files, arithmetic, enrollment), the evaluation's
config, the choice of c on the validation people, and the effect on the shipped model."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from cospeech.config import (DEFAULT_SMOOTH, JITTER_MATCH_FACTOR, MATCH_SMOOTH, MATCH_SMOOTH_GRID,
                             check_smoothing)
from cospeech.enrollment import enroll_style, enrollment_jitter
from cospeech.errors import UserError
from cospeech.eval.metrics import jitter_share
from cospeech.eval.operating_point import choose_jitter_factor
from cospeech.eval.protocol import EvalConfig
from cospeech.generation import WindowGenerator, load_generator
from cospeech.generation.smoothing import matched_smooth_window, smooth_window, window_jitter_share
from cospeech.io import save_motion
from cospeech.style import Style, StyleError, interpolate, load_style, mix, save_style
from conftest import smooth_dirvec
from test_load_generator import speech
from test_style import make_run

FPS, T, D = 15.0, 34, 6
FP = "sha256:" + "0" * 64


def _sines(*hz, amp=1.0):
    t = np.arange(T) / FPS
    x = sum(amp * np.sin(2 * np.pi * f * t + k) for k, f in enumerate(hz))
    return torch.tensor(np.repeat(x[None, :, None], D, axis=2))


def test_window_jitter_share_reads_where_the_power_is():
    assert float(window_jitter_share(torch.zeros(1, T, D))[0]) == 0.0
    assert float(window_jitter_share(torch.full((1, T, D), 0.3))[0]) == 0.0  # a posture is no motion
    assert float(window_jitter_share(_sines(0.6))[0]) < 0.02  # a slow gesture: no jitter
    assert float(window_jitter_share(_sines(5.0))[0]) > 0.97  # a 5 Hz tremor: all jitter
    mixed = float(window_jitter_share(_sines(0.6, 5.0))[0])  # equal power below and above 2 Hz
    assert 0.4 < mixed < 0.6
    two = torch.cat([_sines(0.6), _sines(5.0)])
    assert window_jitter_share(two).shape == (2,)
    with pytest.raises(ValueError, match="windows must be"):
        window_jitter_share(torch.zeros(T, D))


def test_matched_smoothing_takes_the_smallest_sigma_under_the_cap():
    x = (_sines(0.6) + _sines(5.0, amp=0.3)).float()
    share = float(window_jitter_share(x)[0])
    y, (sigma,) = matched_smooth_window(x, share + 1e-9, MATCH_SMOOTH_GRID)
    assert sigma == 0.0 and torch.equal(y, x)  # already under the cap: exactly as sampled
    y, (sigma,) = matched_smooth_window(x, 0.0, MATCH_SMOOTH_GRID)
    assert sigma == MATCH_SMOOTH_GRID[-1] and torch.equal(y, smooth_window(x, sigma))  # none meets it: the largest
    cap = share / 4
    y, (sigma,) = matched_smooth_window(x, cap, MATCH_SMOOTH_GRID)
    k = MATCH_SMOOTH_GRID.index(sigma)
    assert 0 < k < len(MATCH_SMOOTH_GRID) - 1
    assert float(window_jitter_share(y)[0]) <= cap < float(window_jitter_share(smooth_window(x, MATCH_SMOOTH_GRID[k - 1]))[0])
    # each window of a batch gets its own σ
    y, sig = matched_smooth_window(torch.cat([_sines(0.6).float(), x]), cap, MATCH_SMOOTH_GRID)
    assert sig == [0.0, sigma] and torch.equal(y[1:], smooth_window(x, sigma))


def test_the_window_generator_checks_the_cap(tmp_path):
    model, _ = make_run(tmp_path / "run")
    den = model.denoiser
    for bad, msg in ((1.5, "jitter_cap must be a jitter share"), (-0.1, "jitter_cap must"), (True, "jitter_cap must")):
        with pytest.raises(UserError, match=msg):
            WindowGenerator(den, jitter_cap=bad)
    with pytest.raises(UserError, match="not both"):
        WindowGenerator(den, jitter_cap=0.1, smooth=0.6)
    with pytest.raises(UserError, match="ascending"):
        WindowGenerator(den, jitter_cap=0.1, smooth_grid=(0.6, 0.2))
    assert WindowGenerator(den, jitter_cap=0.1).jitter_cap == 0.1


def test_smoothing_choice_values():
    assert check_smoothing("match") == check_smoothing(" Match ") == MATCH_SMOOTH
    assert check_smoothing("0.6") == 0.6 and check_smoothing(0) == 0.0
    for bad in ("smooth", -1, 6, float("nan"), True, None):
        with pytest.raises(UserError, match="'match' or a σ in frames") as e:
            check_smoothing(bad, "--smooth")
        assert "\n" not in str(e.value) and "--smooth" in str(e.value)
    assert EvalConfig().smooth == MATCH_SMOOTH and EvalConfig(smooth="0.6").smooth == 0.6
    with pytest.raises(UserError, match="smooth must be"):
        EvalConfig(smooth="wiggle")
    with pytest.raises(UserError, match="jitter_factor"):
        EvalConfig(jitter_factor=0)


def test_a_style_keeps_its_enrolled_jitter(tmp_path):
    e = np.linspace(-1, 1, 8).astype(np.float32)
    s = Style(e, FP, {"kind": "enrollment"}, jitter=0.04)
    back = load_style(save_style(tmp_path / "a.style.npz", s))
    assert back.jitter == 0.04 and np.array_equal(back.embedding, e)
    bare = load_style(save_style(tmp_path / "b.style.npz", Style(e, FP, {})))
    assert bare.jitter is None  # a file without one: the fixed σ
    with np.load(tmp_path / "b.style.npz") as z:
        assert "jitter" not in z.files
    for bad in (1.5, -0.01, True, "0.1"):
        with pytest.raises(StyleError, match="jitter"):
            Style(e, FP, {}, jitter=bad)
    # arithmetic: the same weights in log space; an endpoint is its source's jitter exactly
    b = Style(-e, FP, {}, jitter=0.01)
    assert interpolate(s, b, 0.0).jitter == 0.04 and interpolate(s, b, 1.0).jitter == 0.01
    assert interpolate(s, b, 0.5).jitter == pytest.approx(0.02, rel=1e-12)  # sqrt(0.04 * 0.01)
    assert mix([s, b], [3, 1]).jitter == pytest.approx(0.04 ** 0.75 * 0.01 ** 0.25, rel=1e-12)
    assert mix([s, Style(-e, FP, {})]).jitter is None


def test_enrollment_records_the_jitter_of_its_span(tmp_path):
    model, _ = make_run(tmp_path / "run")
    motion = smooth_dirvec(200, seed=3)
    from cospeech.skeleton import normalize_vectors
    noisy = motion + 0.08 * np.random.default_rng(0).standard_normal(motion.shape).astype(np.float32)
    jittery = normalize_vectors(noisy).astype(np.float32)
    for name, m in (("calm", motion), ("jittery", jittery)):
        save_motion(tmp_path / f"{name}.npz", m)
    calm, shaky = (enroll_style(tmp_path / "run", tmp_path / f"{n}.npz") for n in ("calm", "jittery"))
    a, b = calm.provenance["frames"]
    assert calm.jitter == enrollment_jitter(motion, a) == jitter_share(motion[a:b])
    assert shaky.jitter > 3 * calm.jitter
    with pytest.raises(UserError, match="enrollment needs 144 frames"):
        enrollment_jitter(motion[:100])


def test_the_loader_matches_only_with_a_known_jitter(tmp_path):
    model, _ = make_run(tmp_path / "run")
    e = np.zeros(256, np.float32)
    assert load_generator(model, None).options["smooth"] == DEFAULT_SMOOTH  # no person: the fixed σ
    assert load_generator(model, e).options["jitter_cap"] is None
    g = load_generator(model, e, reference_jitter=0.6)
    assert g.options["jitter_cap"] == 1.0 and g.options["smooth"] == 0.0  # the cap is a share: at most 1
    for bad in (-0.1, 2.0, "x", True):
        with pytest.raises(UserError, match="reference_jitter"):
            load_generator(model, e, reference_jitter=bad)
    for bad in (0, -1, "x"):
        with pytest.raises(UserError, match="jitter_factor"):
            load_generator(model, e, jitter_factor=bad)


def _row(c, margin_speed, sra=0.6, worlds=("a", "b")):
    ratios = {"arm_amplitude_ratio": 0.9, "speed_ratio": margin_speed, "jitter_ratio": 1.0,
              "coupling_r_ratio": 0.9, "sra": sra}
    return {"jitter_factor": c, "worlds": {w: dict(ratios) for w in worlds}}


def test_the_choice_of_c_must_beat_the_fixed_sigma():
    fixed = _row(None, 0.80)
    assert choose_jitter_factor([_row(1.5, 0.85), _row(2.0, 0.90), _row(2.5, 0.82)], fixed) == 2.0
    assert choose_jitter_factor([_row(1.5, 0.90), _row(2.0, 0.90)], fixed) == 2.0  # a tie: less smoothing
    assert choose_jitter_factor([_row(1.5, 0.79)], fixed) is None  # no better than the fixed σ: keep it
    assert choose_jitter_factor([_row(1.5, 0.90, sra=0.585)], fixed) is None  # 1.5 points of SRA lost
    assert choose_jitter_factor([_row(1.5, 0.90, sra=0.592)], fixed) == 1.5
    with pytest.raises(UserError, match="no jitter factor"):
        choose_jitter_factor([], fixed)
    with pytest.raises(UserError, match="set of worlds"):
        choose_jitter_factor([_row(1.5, 0.9, worlds=("a",))], fixed)


def test_the_package_factor_is_the_recorded_choice():
    """JITTER_MATCH_FACTOR is what the rule gives on the recorded validation measurements (set by hand), and
    it still beats the fixed σ at the confirmation's seeds."""
    record = json.loads((Path(__file__).parents[1] / "docs" / "shipped" / "smoothing_match.json").read_text())
    assert record["split"] == "val" and len(record["worlds"]) == 3
    assert record["fixed_smooth"] == DEFAULT_SMOOTH and tuple(record["grid"]) == MATCH_SMOOTH_GRID
    rows = [{"jitter_factor": r["jitter_factor"], "worlds": r["worlds"]} for r in record["rows"]]
    assert choose_jitter_factor(rows, record["fixed"]) == record["chosen"] == JITTER_MATCH_FACTOR
    c = record["confirm"]
    assert c["seeds"] >= 5 and c["chosen"]["jitter_factor"] == JITTER_MATCH_FACTOR
    assert c["chosen"]["margin"] > c["fixed"]["margin"] and c["holds"]


def test_matched_smoothing_follows_the_person_on_the_shipped_model():
    """The effect it is for: on the shipped model, the same speech, style and noise gives smoother motion for
    a person who moves smoothly (a low enrolled jitter) than for a jittery one, and a cap no window reaches
    leaves the sampler's output exactly as it is."""
    audio = speech(16000 * 8, seed=2) * np.sin(np.linspace(0, 20, 16000 * 8)).astype(np.float32)
    style = np.random.default_rng(0).standard_normal(256).astype(np.float32) * 0.5
    kw = dict(sampler="dpm_solver_pp_sde", steps=15, seed=0)
    calm = load_generator("model", style, reference_jitter=0.005, **kw).generate(audio)
    lively = load_generator("model", style, reference_jitter=0.05, **kw).generate(audio)
    assert jitter_share(calm) < 0.7 * jitter_share(lively), (jitter_share(calm), jitter_share(lively))
    raw = load_generator("model", style, smooth=0, **kw).generate(audio)
    assert np.array_equal(load_generator("model", style, reference_jitter=1.0, **kw).generate(audio), raw)
