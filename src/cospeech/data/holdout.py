"""Held-out validation identities: the people refinement leaves out so that the
guidance operating point g_s can be chosen on people the adapter never saw.

The choice is a pure function of the corpus index (names, domains, clip
counts), so ``cospeech train refine`` and ``cospeech tune-guidance`` agree on
it without passing lists around, and a second run picks the same people.
Only identities with at least two clips, the first one long enough to enroll
from (144 frames), qualify: validation enrolls on the first clip and
generates for the speech of another one.
"""

from __future__ import annotations

from collections import defaultdict

from ..errors import UserError
from ..timebase import ENROLL_FRAMES

#: the split validation identities come from (the prior's own speakers stay in: the prior saw them)
VAL_SPLIT = "encoder"


def _evenly(names: list[str], k: int) -> list[str]:
    """``k`` of the sorted ``names``, evenly spaced (centred in their strata)."""
    n = len(names)
    return [names[(2 * i + 1) * n // (2 * k)] for i in range(k)]


def validation_speakers(corpus, k: int, *, split: str = VAL_SPLIT) -> list[str]:
    """``k`` identities of ``split`` that qualify (module doc), balanced across capture domains.

    The domains take turns (in name order), each giving at most half of its
    eligible identities, so no domain is emptied out of training; within a
    domain the picks are evenly spaced over the sorted names.  Returns the
    names sorted; ``[]`` for ``k = 0``.  UserError when ``k`` is negative or
    more than the corpus can give.
    """
    if k < 0:
        raise UserError(f"refine.val_speakers must be >= 0, got {k}")
    if k == 0:
        return []
    clips: dict[tuple[str, str], list[int]] = defaultdict(list)
    for e in corpus.select(split=split):
        clips[e["domain"], e["speaker"]].append(e["n_frames"])
    by_domain: dict[str, list[str]] = defaultdict(list)
    for (domain, speaker), frames in sorted(clips.items()):
        if len(frames) >= 2 and frames[0] >= ENROLL_FRAMES:
            by_domain[domain].append(speaker)
    caps = {d: len(v) // 2 for d, v in by_domain.items()}
    if k > sum(caps.values()):
        raise UserError(f"refine.val_speakers={k}: split {split!r} has {sum(caps.values())} identities to spare "
                        f"for validation (at most half of each domain's identities with >= 2 clips, the first >= "
                        f"{ENROLL_FRAMES} frames)")
    take = dict.fromkeys(by_domain, 0)
    while sum(take.values()) < k:
        for d in sorted(by_domain):
            if take[d] < caps[d] and sum(take.values()) < k:
                take[d] += 1
    return sorted(s for d, names in by_domain.items() for s in _evenly(names, take[d]))
