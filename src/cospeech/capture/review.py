"""Manual review of a take: mark excluded intervals.

The paper's dataset left out headset wearing/removal, non-conversational
stretches and technical faults by manual review.  A take records them as
``meta.json["excluded"]``: sorted, merged ``[start_s, end_s]`` pairs in take
time (seconds since the take epoch, the clock of ``motion.jsonl``).
Conversion (:mod:`.convert`) drops every frame inside them.

Times on the command line (``cospeech capture review SESSION --exclude
0:00-0:07,3:10-3:30``) are ``S``, ``M:SS`` or ``H:MM:SS``, each with an
optional fraction (``1:02.5``).
"""

from __future__ import annotations

from pathlib import Path

from .folder import read_meta, write_json_atomic
from .session import META, SessionError, validate_intervals

def parse_time(text: str) -> float:
    """``"75"``, ``"1:15"``, ``"0:01:15.5"`` -> seconds (float)."""
    s = text.strip()
    parts = s.split(":")
    if not 1 <= len(parts) <= 3 or not all(parts):
        raise SessionError(f"bad time {text!r} (use S, M:SS or H:MM:SS)")
    try:
        nums = [float(p) if i == len(parts) - 1 else int(p) for i, p in enumerate(parts)]
    except ValueError:
        raise SessionError(f"bad time {text!r} (use S, M:SS or H:MM:SS)") from None
    if any(n < 0 for n in nums) or any(n >= 60 for n in nums[1:]):
        raise SessionError(f"bad time {text!r}: minutes and seconds after a ':' must be below 60")
    sec = 0.0
    for n in nums:
        sec = sec * 60 + n
    return sec


def parse_intervals(text: str) -> list[list[float]]:
    """``"0:00-0:07,3:10-3:30"`` -> ``[[0, 7], [190, 210]]`` (sorted, merged)."""
    out = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        if part.count("-") != 1:
            raise SessionError(f"bad interval {part!r} (use START-END, e.g. 0:00-0:07)")
        a, b = part.split("-")
        out.append([parse_time(a), parse_time(b)])
    return validate_intervals(out, "--exclude")


def format_time(sec: float) -> str:
    m, s = divmod(float(sec), 60)
    return f"{int(m)}:{s:05.2f}"


def set_excluded(session, intervals, *, add: bool = False) -> dict:
    """Replace (or with ``add``, extend) a take's excluded intervals; returns the meta.

    The ``meta.json`` is rewritten atomically.  Intervals may extend past the
    take's end (they are clipped when converting).
    """
    session = Path(session)
    meta = read_meta(session)
    new = validate_intervals([list(map(float, iv)) for iv in intervals])
    meta["excluded"] = validate_intervals(meta["excluded"] + new) if add else new
    write_json_atomic(session / META, meta)
    return meta


def describe(session) -> str:
    """A few lines about a take: duration, tracking, excluded time."""
    m = read_meta(session)
    mo = m["motion"]
    dur = mo["t_last"] - mo["t_first"]
    ex = m["excluded"]
    lost = sum(max(0.0, min(e, mo["t_last"]) - max(s, mo["t_first"])) for s, e in ex)
    tr = ", ".join(f"{k} {100 * v:.0f}%" for k, v in mo["tracked"].items())
    lines = [f"take {m['id']}: {format_time(dur)} of motion ({mo['frames']} frames), "
             f"{m['audio']['duration_s']:.1f} s of audio at {m['audio']['sample_rate']} Hz",
             f"  tracked: {tr}",
             f"  excluded: {', '.join(f'{format_time(s)}-{format_time(e)}' for s, e in ex) or 'none'}"
             f" ({lost:.1f} s); kept {max(dur - lost, 0):.1f} s"]
    return "\n".join(lines)
