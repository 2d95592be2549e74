"""The choice of the temporal smoothing σ on validation people (cospeech.eval.operating_point.choose_smoothing)."""
import pytest

from cospeech.errors import UserError
from cospeech.eval.operating_point import MOTION_BARS, bar_margin, choose_smoothing


def ratios(amp=1.0, speed=1.0, jitter=1.0, r=1.0) -> dict:
    return {"arm_amplitude_ratio": amp, "speed_ratio": speed, "jitter_ratio": jitter, "coupling_r_ratio": r}


def test_the_margin_is_the_smallest_relative_distance_to_a_bar():
    # at real's motion the tightest bar is speed <= 1.25: (1.25 - 1) / 1.25 = 0.2
    assert bar_margin(ratios()) == pytest.approx(0.2)
    # jitter 1.9 x: (2 - 1.9) / 2 = 0.05, the smallest
    assert bar_margin(ratios(jitter=1.9)) == pytest.approx(0.05)
    # amplitude 0.6 x misses its bar: (0.6 - 0.75) / 0.75 = -0.2
    assert bar_margin(ratios(amp=0.6)) == pytest.approx(-0.2)
    # speed is two-sided: too slow and too fast both cost
    assert bar_margin(ratios(speed=0.7)) == pytest.approx((0.7 - 0.75) / 0.75)
    assert bar_margin(ratios(speed=1.4)) == pytest.approx((1.25 - 1.4) / 1.25)
    assert [k for k, _, _ in MOTION_BARS].count("speed_ratio") == 2


def test_the_sigma_that_keeps_every_world_wins_over_one_that_is_best_in_one():
    # σ 0.7 is better in world a but misses world b's speed; σ 0.6 passes both (the session-18 case)
    rows = [{"smooth": 0.55, "worlds": {"a": ratios(jitter=2.04), "b": ratios(speed=0.785)}},
            {"smooth": 0.6, "worlds": {"a": ratios(jitter=1.90), "b": ratios(speed=0.767)}},
            {"smooth": 0.7, "worlds": {"a": ratios(jitter=1.68), "b": ratios(speed=0.740)}}]
    assert choose_smoothing(rows) == 0.6
    # with world a alone, the smoother σ wins
    assert choose_smoothing([{"smooth": r["smooth"], "worlds": {"a": r["worlds"]["a"]}} for r in rows]) == 0.7
    # the order of the rows does not matter
    assert choose_smoothing(rows[::-1]) == 0.6


def test_a_tie_goes_to_less_smoothing():
    rows = [{"smooth": 1.0, "worlds": {"a": ratios()}}, {"smooth": 0.4, "worlds": {"a": ratios()}}]
    assert choose_smoothing(rows) == 0.4


def test_bad_choices_are_one_line_errors():
    with pytest.raises(UserError, match="no smoothing"):
        choose_smoothing([])
    with pytest.raises(UserError, match="same"):
        choose_smoothing([{"smooth": 0.5, "worlds": {"a": ratios()}}, {"smooth": 0.6, "worlds": {"b": ratios()}}])
    with pytest.raises(UserError, match="same"):
        choose_smoothing([{"smooth": 0.5, "worlds": {}}])
    with pytest.raises(UserError, match="no bar"):
        bar_margin(ratios(), ())
    with pytest.raises(UserError, match="bound"):
        bar_margin(ratios(), (("jitter_ratio", 2.0, "below"),))


def test_the_package_default_is_the_recorded_choice():
    """DEFAULT_SMOOTH is what the rule gives on the recorded validation measurements (set by hand)."""
    import json
    from pathlib import Path

    from cospeech.config import DEFAULT_SMOOTH

    record = json.loads((Path(__file__).parents[1] / "docs" / "shipped" / "smoothing.json").read_text())
    assert record["split"] == "val"
    rows = [{"smooth": r["smooth"], "worlds": {n: c["ours"] for n, c in r["worlds"].items()}} for r in record["rows"]]
    assert len(rows[0]["worlds"]) == 3
    assert choose_smoothing(rows) == record["chosen"] == DEFAULT_SMOOTH
