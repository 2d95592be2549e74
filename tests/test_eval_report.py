"""The evaluation report: metrics.json shape (issue 6), report.md / report.html / figures, atomic writes."""

import json
import math

import numpy as np
import pytest

from cospeech.errors import UserError
from cospeech.eval.report import write_report

SEEDS = 3
L = "list"  # a per-seed list of numbers
N = "number"
#: metrics.json as issue 6 specifies it; dicts whose values are L or N must match key for key.
COND = {"sra": L, "fgd": L}
SET = {"chance": N, "ceiling": {"sra": L}, "prior": COND, "wrong": {"sra": L, "owner": L, "fgd": L}, "ours": COND}
ISSUE_SHAPE = {
    "main": {"mocap": SET, "quest": SET, "tts": {"chance": N, "ours": {"sra": L}, "wrong": {"sra": L, "owner": L}}},
    "robot": {"chance": N, "ceiling": {"sra": L}, "prior": {"sra": L}, "wrong": {"sra": L, "owner": L},
              "ours": {"sra": L}},
    "sweep": {"mocap": {g: COND for g in ("4", "5", "6", "7")}, "quest": {g: COND for g in ("4", "5", "6", "7")}},
    "ablation": {k: COND for k in ("frozen_ce", "vae_scratch", "det_scratch", "ours", "lora")},
    "encoders": {"tcn": N, "gru": N, "attention": N},
    "stats": {k: {"speed": N, "jerk": N} for k in ("real", "prior", "ours")},
    "config": dict, "version": str,
}
def check_shape(m, shape=ISSUE_SHAPE, seeds=SEEDS, path=""):
    """Assert ``m`` has the issue's shape.  Per-condition dicts (all values per-seed lists) match key for
    key; other dicts may hold extra keys ("other keys may be added").  What the rates are:
    :func:`check_window_counts`."""
    if shape in (L, N):
        vals = m if shape == L else [m]
        assert (isinstance(m, list) and len(m) == seeds) if shape == L else isinstance(m, (int, float)), path
        assert all(isinstance(x, (int, float)) and math.isfinite(x) for x in vals), path
        return
    if shape in (dict, str):
        assert isinstance(m, shape), path
        return
    assert isinstance(m, dict), path
    assert not set(shape) - set(m), f"{path}: missing {set(shape) - set(m)}"
    if all(v == L for v in shape.values()):
        assert set(m) == set(shape), f"{path}: keys {sorted(m)} != {sorted(shape)}"
    for k, v in shape.items():
        check_shape(m[k], v, seeds, f"{path}.{k}".strip("."))


def _count(rate: float, n: int) -> int:
    """``rate`` · ``n`` as the whole number of windows it must be (AssertionError otherwise)."""
    k = round(rate * n)
    assert abs(rate * n - k) < 1e-6 and 0 <= k <= n, f"{rate} is not a count of {n} windows"
    return k


def check_window_counts(m):
    """SRA = |{x : ĉ(x) = target(x)}| / |X| over the judged windows X of a domain's test people
    (``test_sets``): every per-seed SRA and owner rate of the main table, the sweep and (on the primary
    domain) the robot table is a whole number of those windows over their number; a window of the
    wrong-embedding control is assigned to its target or to its style's owner, never both (target ≠
    owner), so the two counts add up to at most |X|; chance is 1 / (number of people)."""
    checked = 0
    for d, people in m["test_sets"].items():
        n = sum(p["evaluation_windows"] for p in people.values())
        tables = [m["main"].get(d, {}), *m.get("sweep", {}).get(d, {}).values()]
        if d == m["config"].get("primary") and "robot" in m:
            tables.append(m["robot"])
        for t in tables:
            if "chance" in t:
                assert t["chance"] == pytest.approx(1 / len(people), abs=1e-12), d
            rows = [t] if "sra" in t else [v for v in t.values() if isinstance(v, dict) and "sra" in v]
            for row in rows:
                sra = [_count(v, n) for v in row["sra"]]
                owner = [_count(v, n) for v in row.get("owner", [])]
                assert all(a + b <= n for a, b in zip(sra, owner)), (d, row)
                checked += len(sra) + len(owner)
    assert checked > 0


#: judged windows per test person of :func:`fake_metrics` (7 mocap and 10 quest people)
FAKE_WINDOWS = 6


def fake_metrics(seeds=SEEDS, seed=0):
    rng = np.random.default_rng(seed)
    n = {"mocap": 7 * FAKE_WINDOWS, "quest": 10 * FAKE_WINDOWS}

    def fr(d="mocap", top=None):  # per-seed rates: whole numbers of the domain's windows
        return (rng.integers(0, (top or n[d] // 2) + 1, seeds) / n[d]).tolist()

    def fgd():
        return rng.uniform(5, 40, seeds).tolist()

    def one_set(c, d):
        return {"chance": c, "ceiling": {"sra": [round(0.8 * n[d]) / n[d]] * seeds}, "prior": {"sra": fr(d, n[d]), "fgd": fgd()},
                "wrong": {"sra": fr(d), "owner": fr(d), "fgd": fgd()}, "ours": {"sra": fr(d, n[d]), "fgd": fgd()}}
    return {
        "main": {"mocap": one_set(1 / 7, "mocap"), "quest": one_set(0.1, "quest"),
                 "tts": {"chance": 1 / 7, "ours": {"sra": fr()}, "wrong": {"sra": fr(), "owner": fr()},
                         "voices": ["a", "b"], "per_voice": {v: {"ours": fr(), "wrong": fr(), "owner": fr()}
                                                             for v in ("a", "b")}}},
        "robot": {"chance": 1 / 7, "ceiling": {"sra": [0.5] * seeds}, "prior": {"sra": fr()},
                  "wrong": {"sra": fr(), "owner": fr()}, "ours": {"sra": fr()}},
        "sweep": {d: {g: {"sra": fr(d, n[d]), "fgd": fgd()} for g in ("4", "5", "6", "7")} for d in ("mocap", "quest")},
        "sweep_prior": {d: {"fgd": fgd()} for d in ("mocap", "quest")},
        "ablation": {k: {"sra": fr(), "fgd": fgd()}
                     for k in ("frozen_ce", "vae_scratch", "det_scratch", "ours", "lora")},
        "encoders": {"tcn": 0.6, "gru": 0.7, "attention": 0.8},
        "encoders_detail": {k: {"mocap": v, "quest": v / 2, "chance": {"mocap": 1 / 7, "quest": 0.1}}
                            for k, v in (("tcn", 0.6), ("gru", 0.7), ("attention", 0.8))},
        "stats": {k: {"speed": 0.01, "jerk": 0.002, "beat": 0.5, "diversity": 3.0} for k in ("real", "prior", "ours")},
        "config": {"seeds": list(range(seeds)), "g_s": 6.0, "g_a": 1.15, "primary": "mocap", "sampler": "ddim",
                   "steps": 50, "models": {"model": {"path": "runs/model"}}},
        "version": "0.1.0", "elapsed_s": 12.0,
        "test_sets": {d: {f"{d}-{i}": {"prototype_windows": 12, "evaluation_windows": FAKE_WINDOWS} for i in range(k)}
                      for d, k in (("mocap", 7), ("quest", 10))},
    }


def test_the_checker_accepts_the_issue_shape_and_rejects_deviations():
    m = fake_metrics()
    check_shape(m)
    check_window_counts(m)
    bad = fake_metrics()
    del bad["main"]["quest"]["wrong"]["owner"]
    with pytest.raises(AssertionError):
        check_shape(bad)
    n = 7 * FAKE_WINDOWS
    for where, value in ((("robot", "ours"), [0.5 + 0.1 / n] * SEEDS),  # not a whole number of windows
                         (("robot", "ours"), [(n + 1) / n] * SEEDS),  # more hits than windows
                         (("main", "mocap", "chance"), 1 / 6),  # 7 people
                         (("main", "mocap", "wrong"), None)):  # a window counted for target and owner
        bad = fake_metrics()
        t = bad
        for k in where[:-1]:
            t = t[k]
        if value is None:
            t[where[-1]]["sra"] = t[where[-1]]["owner"] = [(n // 2 + 1) / n] * SEEDS
        elif isinstance(value, list):
            t[where[-1]]["sra"] = value
        else:
            t[where[-1]] = value
        with pytest.raises(AssertionError):
            check_window_counts(bad)
    bad = fake_metrics()
    bad["ablation"]["lora"]["fgd"] = [1.0]  # one value per seed
    with pytest.raises(AssertionError):
        check_shape(bad)


def test_report_files_tables_and_embedded_figures(tmp_path):
    m = fake_metrics()
    out = write_report(m, tmp_path / "rep")
    assert {p.name for p in out.iterdir()} == {"metrics.json", "report.md", "report.html", "figures"}
    figs = sorted(p.name for p in (out / "figures").iterdir())
    assert figs == ["main_sra.png", "robot_sra.png", "sweep.png"]
    assert all((out / "figures" / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in figs)
    back = json.loads((out / "metrics.json").read_text())
    check_shape(back)
    assert back == json.loads(json.dumps(m))
    md = (out / "report.md").read_text()
    for title in ("Personalization", "Guidance sweep", "Robot space", "Style-encoder selection", "ablations",
                  "Motion statistics", "Configuration"):
        assert title in md
    mu, sd = np.mean(m["main"]["mocap"]["ours"]["sra"]) * 100, np.std(m["main"]["mocap"]["ours"]["sra"], ddof=1) * 100
    assert f"{mu:.1f} ± {sd:.1f}" in md  # mean ± sample s.d., in %
    assert "](figures/sweep.png)" in md
    page = (out / "report.html").read_text()
    assert page.count("src='data:image/png;base64,") == 3 and "figures/" not in page.split("<body>")[1].split("<img")[0]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # temp dir gone


def test_partial_metrics_and_nan_become_null(tmp_path):
    m = {"robot": fake_metrics()["robot"], "config": {"g_s": 6.0}, "version": "x"}
    m["robot"]["ours"]["sra"][0] = float("nan")
    out = write_report(m, tmp_path / "r")
    assert json.loads((out / "metrics.json").read_text())["robot"]["ours"]["sra"][0] is None
    assert [p.name for p in (out / "figures").iterdir()] == ["robot_sra.png"]
    assert "Robot space" in (out / "report.md").read_text()


def test_writing_into_an_existing_directory_keeps_other_files(tmp_path):
    out = tmp_path / "demo"
    (out / "videos").mkdir(parents=True)
    (out / "videos" / "a.mp4").write_bytes(b"x")
    (out / "figures").mkdir()
    (out / "figures" / "stale.png").write_bytes(b"old")
    (out / "metrics.json").write_text("{}")
    write_report(fake_metrics(), out)
    assert (out / "videos" / "a.mp4").read_bytes() == b"x"
    assert not (out / "figures" / "stale.png").exists() and (out / "figures" / "sweep.png").exists()
    check_shape(json.loads((out / "metrics.json").read_text()))
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_bad_output_paths(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(UserError):
        write_report(fake_metrics(), tmp_path / "f")
    with pytest.raises(UserError):
        write_report(fake_metrics(), tmp_path / "no" / "such")


def test_operating_point_section_when_the_model_was_tuned(tmp_path):
    m = fake_metrics()
    assert "Operating point" not in (write_report(m, tmp_path / "a") / "report.md").read_text()
    row = lambda s, r, f: {"sra": [s, s + 0.1], "robot_sra": [r, r], "fgd": [f, f]}  # noqa: E731
    m["config"]["g_s"] = 2.0
    m["config"]["operating_point"] = {"g_s": 2.0, "previous_g_s": 6.0, "speakers": ["a", "b", "c"],
                                      "curve": {"chance": 1 / 3, "prior": row(0.3, 0.3, 9.0),
                                                "points": {"4": row(0.6, 0.2, 8.0), "2": row(0.5, 0.5, 7.0)}}}
    md = (write_report(m, tmp_path / "b") / "report.md").read_text()
    sec = md.split("## Operating point")[1].split("\n## ")[0]
    assert "g_s = 2 was chosen" in sec and "3 held-in identities" in sec and "overrode" not in sec
    lines = [ln for ln in sec.splitlines() if ln.startswith("| ")]
    assert lines[0] == "| g_s | human SRA (%) | robot SRA (%) | FGD |"
    assert [ln.split(" | ")[0] for ln in lines[1:]] == ["| frozen prior", "| 2 (chosen)", "| 4"]  # sorted by g_s
    assert "| 2 (chosen) | 55.0 ± 7.1 | 50.0 ± 0.0 | 7.00 ± 0.00 |" in sec
    m["config"]["g_s"] = 6.0  # an explicit --gs is reported as an override
    assert "overrode it with g_s = 6.0" in (write_report(m, tmp_path / "c") / "report.md").read_text()
