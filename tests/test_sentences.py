"""The deterministic conversational sentence generator."""

import re

import pytest

from cospeech.data.sentences import TOPICS, SentenceGenerator
from cospeech.errors import UserError


def test_same_seed_same_text():
    a, b = SentenceGenerator(42), SentenceGenerator(42)
    assert [a.sentence() for _ in range(50)] == [b.sentence() for _ in range(50)]
    assert SentenceGenerator(7).paragraph(6) == SentenceGenerator(7).paragraph(6)
    assert SentenceGenerator(1).paragraph(6) != SentenceGenerator(2).paragraph(6)


def test_sentences_are_well_formed():
    g = SentenceGenerator(3)
    for _ in range(500):
        s = g.sentence()
        assert s[0].isupper() and s[-1] in ".!?"
        assert "  " not in s and " ," not in s and ",," not in s and ",." not in s
        assert 1 <= len(s.split()) <= 40


def test_varied_output():
    g = SentenceGenerator(0)
    sents = [g.sentence() for _ in range(2000)]
    words = set()
    for s in sents:
        words |= set(re.findall(r"[a-z']+", s.lower()))
    assert len(words) >= 300            # a few hundred words of vocabulary in use
    assert len(set(sents)) >= 1500      # rarely repeats
    assert sum(s.endswith("?") for s in sents) > 50   # questions
    assert sum(s.endswith("!") for s in sents) > 50   # exclamations
    assert sum(s.count(",") >= 2 for s in sents) > 300  # lists and asides
    firsts = {s.split()[0] for s in sents}
    assert len(firsts) >= 20            # many different openings


def test_paragraph_stays_on_topic():
    g = SentenceGenerator(5)
    p = g.paragraph(6, topic="cooking")
    assert len(re.findall(r"[.!?](\s|$)", p)) >= 6
    phrases = {t.name: set(t.did + t.doing + t.things + t.places + t.verdicts) for t in TOPICS}
    assert any(ph in p for ph in phrases["cooking"])
    others = {ph for k, v in phrases.items() if k != "cooking" for ph in v
              if len(ph.split()) > 1 and not any(ph in mine for mine in phrases["cooking"])}
    assert not any(re.search(rf"\b{re.escape(ph)}\b", p) for ph in others)
    assert {t.name for t in TOPICS} >= {"market", "travel", "cooking", "work"}
    with pytest.raises(UserError):
        g.paragraph(0)
    with pytest.raises(UserError, match="unknown topic"):
        g.sentence(topic="astrophysics")
