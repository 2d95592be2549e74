"""Fuzzing the BVH reader and the BEAT adapter: 13,000 mutated files.

Every mutated file must either parse (and then forward kinematics runs and
gives finite-or-inf numbers, never an exception) or raise a UserError, and
no single file may take long (no hang: the reader is linear in the input).
Files are small and parsed from strings in-process to keep this fast.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest

from cospeech.data import bvh
from cospeech.data.bvh.to_ted import BEAT_MAP, bvh_to_ted
from cospeech.errors import UserError
from test_sources_make import beat_skeleton, ik_bvh_text, world_motion

N_GENERIC = 10000
N_BEAT = 3000
JUNK = ["", "{", "}", "nan", "-", "1e400", "-1e400", "JOINT", "JOINT x", "End Site", "\n", "\n\n",
        "CHANNELS 9", "CHANNELS 3 Xrotation", "CHANNELS -1", "\x00", "MOTION", "HIERARCHY", "ROOT r",
        "OFFSET", "OFFSET 1 2", "Frames: 999999999", "Frames: -3", "Frame Time: 0", "Frame Time: nan",
        "Frame Time: 1e-300", ".0", "0x10", "1,5", "١٢", "\t", "\r", "\ufeff", "é", "9" * 400,
        "Xposition", "Zrotation Zrotation", "}" * 50, "{" * 50]


def generic_text() -> str:
    """A small BVH with two position/rotation mixes, nested joints and End Sites."""
    return """HIERARCHY
ROOT Hips
{
\tOFFSET 0 90 0
\tCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
\tJOINT Spine
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT Head
\t\t{
\t\t\tOFFSET 0 20 1
\t\t\tCHANNELS 2 Xrotation Zrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0 10 0
\t\t\t}
\t\t}
\t}
\tJOINT Leg
\t{
\t\tOFFSET 10 -5 0
\t\tCHANNELS 4 Xposition Zrotation Yrotation Xrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -40 0
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.008333
1 90 2 10 20 30 1 2 3 4 5 9 7 8 9
2 91 3 11 21 31 2 3 4 5 6 9 8 9 10
3 92 4 12 22 32 3 4 5 6 7 9 9 10 11
"""


def mutate(text: str, rng: np.random.Generator) -> str:
    """One random mutation: truncation, insertion, deletion, replacement, line ops, number swaps."""
    kind = int(rng.integers(8))
    n = len(text)
    cut = int(rng.integers(0, n + 1))
    if kind == 0:
        return text[:cut]
    if kind == 1:
        return text[:cut] + JUNK[rng.integers(len(JUNK))] + text[cut:]
    if kind == 2:
        return text[:cut] + text[cut + int(rng.integers(1, 40)):]
    if kind == 3:
        return text[:cut] + JUNK[rng.integers(len(JUNK))] + text[cut + int(rng.integers(1, 12)):]
    lines = text.split("\n")
    i, j = (int(v) for v in rng.integers(0, len(lines), 2))
    if kind == 4:
        lines.insert(j, lines[i])
    elif kind == 5:
        lines[i], lines[j] = lines[j], lines[i]
    elif kind == 6:
        del lines[i]
    else:
        toks = lines[i].split(" ")
        k = int(rng.integers(len(toks)))
        toks[k] = str(rng.choice(["0", "-0", "1e308", "-7", "3.5", "nan", "inf", "12345678901234567890",
                                  "x", "", "1e-320"]))
        lines[i] = " ".join(toks)
    return "\n".join(lines)


def _check_one(text: str, beat: bool) -> str:
    """'ok' or 'error'; anything but UserError propagates and fails the test."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            b = bvh.parse_bvh(text)
            if beat:
                bvh_to_ted(b, BEAT_MAP)
            else:
                with np.errstate(all="ignore"):
                    pos = bvh.forward_kinematics(b, end_sites=True)
                assert pos.shape[0] == b.n_frames
                assert not np.isnan(b.frames).any()
        except UserError as e:
            assert str(e)  # a clear, non-empty message
            return "error"
    return "ok"


@pytest.mark.parametrize("which, count", [("generic", N_GENERIC), ("beat", N_BEAT)])
def test_mutated_files_parse_or_raise_user_error(which, count):
    if which == "generic":
        base, seed = generic_text(), 1
    else:
        base, seed = ik_bvh_text(world_motion(3, 120, seed=2), beat_skeleton(), fps=120), 2
    rng = np.random.default_rng(seed)
    results = {"ok": 0, "error": 0}
    worst = 0.0
    t0 = time.perf_counter()
    for k in range(count):
        text = mutate(base, rng)
        if k % 3 == 0:  # stack a second mutation on a third of the cases
            text = mutate(text, rng)
        t = time.perf_counter()
        results[_check_one(text, beat=which == "beat")] += 1
        worst = max(worst, time.perf_counter() - t)
    total = time.perf_counter() - t0
    # both outcomes occur, and no single file is slow (the whole set takes seconds)
    assert results["ok"] > count * 0.05 and results["error"] > count * 0.2, results
    assert worst < 2.0, f"slowest file took {worst:.2f} s"
    assert total < 60, f"{count} files took {total:.1f} s"


def test_frames_count_beyond_data_is_fast_on_a_beat_file():
    """The bvhio failure mode: a BEAT header claiming far more frames than present."""
    text = ik_bvh_text(world_motion(40, 120), beat_skeleton(), fps=120, declared_frames=10 ** 9,
                       trailing=".0\n")
    t = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        b = bvh.parse_bvh(text)
    dv, _ = bvh_to_ted(b, BEAT_MAP)
    assert b.n_frames == 40 and len(dv) == 5 and time.perf_counter() - t < 2.0
    said = " ".join(str(w.message) for w in caught)
    assert "Frames: 1000000000" in said and "trailing line" in said
