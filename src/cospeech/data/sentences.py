"""Deterministic generator of conversational English (co-speech monologue material).

The synthetic co-speech world needs lots of speech that sounds like people
talking — stories, opinions, directions, lists, asides, questions — to feed
the TTS voices.  :class:`SentenceGenerator` fills a small grammar of
templates from a vocabulary of several hundred words, grouped by topic so
that a paragraph stays on one subject.  No downloads; the same seed always
gives the same text (Python's :class:`random.Random`, whose integer seeding
and ``choice``/``random`` streams are stable across Python 3 versions).

>>> g = SentenceGenerator(0)
>>> g.sentence()            # doctest: +SKIP
'So last weekend my cousin walked down to the market, and honestly, it was packed.'
"""

from __future__ import annotations

import random
import re
from dataclasses import dataclass

from ..errors import UserError


@dataclass(frozen=True)
class Topic:
    """Vocabulary of one subject; every field is a tuple of phrases."""

    name: str
    did: tuple[str, ...]        # past-tense verb phrases: "walked down to the market"
    doing: tuple[str, ...]      # gerund phrases: "walking around the old town"
    things: tuple[str, ...]     # countable noun phrases (plural): "fresh tomatoes"
    places: tuple[str, ...]     # "the little bakery on the corner"
    verdicts: tuple[str, ...]   # clauses about how it went: "it was packed"
    subject: str                # what the topic is "about": "the market"


TOPICS: tuple[Topic, ...] = (
    Topic("market",
          did=("walked down to the market", "went shopping for groceries", "bought way too much fruit",
               "tried the new cheese stall", "queued for fresh bread", "picked up some flowers for my mum"),
          doing=("haggling over the price of apples", "carrying six heavy bags home",
                 "looking for ripe avocados", "tasting every kind of olive"),
          things=("fresh tomatoes", "little jars of honey", "huge loaves of bread", "strawberries",
                  "bunches of tulips", "spicy sausages"),
          places=("the market", "the little bakery on the corner", "the farm stand by the river",
                  "the supermarket near the station"),
          verdicts=("it was packed", "the prices were ridiculous", "everything smelled amazing",
                    "they had run out of almost everything",
                    "the queue went all the way around the block", "I went home with way more than I planned"),
          subject="shopping"),
    Topic("travel",
          did=("drove out to the coast", "missed the last train home", "booked a cheap flight to Lisbon",
               "got lost in the old town", "took the night bus across the border", "rented a tiny car"),
          doing=("waiting at the airport", "hiking up to the lighthouse",
                 "trying to read a map in the rain", "packing everything into one suitcase"),
          things=("train tickets", "postcards", "sandwiches for the road", "blisters", "hotel keys",
                  "maps"),
          places=("the coast", "the mountains", "a tiny village in the hills", "the central station",
                  "the harbour"),
          verdicts=("the view was unbelievable", "the whole trip took forever", "it rained the entire time",
                    "it turned out to be the best week of the year",
                    "we ended up sleeping in the car", "the locals were incredibly friendly"),
          subject="travelling"),
    Topic("cooking",
          did=("cooked dinner for everyone", "burned the rice again", "tried a new curry recipe",
               "baked a chocolate cake", "made soup from whatever was left in the fridge"),
          doing=("chopping a mountain of onions", "waiting for the dough to rise",
                 "cleaning up the kitchen", "stirring a giant pot of sauce"),
          things=("onions", "fresh herbs", "dirty pans", "spices", "eggs", "potatoes"),
          places=("the kitchen", "my grandmother's house", "the barbecue in the garden"),
          verdicts=("it actually tasted pretty good", "the smoke alarm went off twice",
                    "nobody left a single crumb", "it was way too salty",
                    "everyone asked for the recipe", "we ordered pizza in the end"),
          subject="cooking"),
    Topic("work",
          did=("stayed late at the office", "gave a presentation to the whole team",
               "finally finished the big report", "had three meetings in a row", "asked my boss for a day off"),
          doing=("answering emails", "fixing the printer", "preparing the slides",
                 "sitting in traffic on the way in"),
          things=("deadlines", "spreadsheets", "meetings", "cups of coffee", "phone calls", "sticky notes"),
          places=("the office", "the meeting room upstairs", "the new building downtown"),
          verdicts=("nobody had any idea what was going on", "it went better than I expected",
                    "the projector stopped working halfway through", "we were done by lunchtime",
                    "my boss actually said thank you", "the whole plan changed at the last minute"),
          subject="work"),
    Topic("home",
          did=("tried to fix the old bike", "painted the spare room", "called the landlord about the heating",
               "spent the whole afternoon in the garden", "finally cleaned out the garage"),
          doing=("moving the sofa around", "putting up shelves", "looking for the remote",
                 "planting tomatoes along the fence"),
          things=("boxes", "old photos", "tools", "plants", "cushions", "light bulbs"),
          places=("the garden", "the attic", "the living room", "the shed out the back"),
          verdicts=("it looked completely different afterwards", "the whole thing fell apart",
                    "it took twice as long as I thought", "I was really proud of it",
                    "there was paint absolutely everywhere", "the neighbours came over to help"),
          subject="the house"),
    Topic("music",
          did=("started learning the guitar", "went to a concert in the park", "found my old piano books",
               "joined a choir", "listened to that album all weekend"),
          doing=("practising the same three chords", "singing in the car", "tuning the guitar",
                 "dancing in the kitchen"),
          things=("songs", "records", "drums", "tickets", "headphones", "guitar strings"),
          places=("the concert hall", "a tiny jazz bar", "the park", "the music shop downtown"),
          verdicts=("the band was incredible", "the sound was terrible", "everyone was singing along",
                    "my fingers were sore for days",
                    "the crowd went completely wild", "I had that tune stuck in my head all week"),
          subject="music"),
    Topic("sport",
          did=("ran my first ten kilometres", "played football with the neighbours", "went swimming before work",
               "watched the final with my friends", "signed up for a tennis class"),
          doing=("stretching in the cold", "running up the hill", "cheering for the wrong team",
                 "trying to catch my breath"),
          things=("trainers", "water bottles", "medals", "tennis balls", "goals", "muscles I didn't know I had"),
          places=("the stadium", "the pool", "the park by the lake", "the gym around the corner"),
          verdicts=("my legs were shaking afterwards", "we lost by one point", "it was freezing",
                    "I actually enjoyed it",
                    "I could barely walk the next day", "we won in the last minute"),
          subject="sport"),
    Topic("people",
          did=("met an old friend from school", "went to my cousin's wedding", "had lunch with my grandparents",
               "helped my neighbour move house", "threw a surprise party for my sister"),
          doing=("catching up on old stories", "looking at baby pictures", "talking about the good old days",
                 "trying to remember everyone's names"),
          things=("presents", "balloons", "speeches", "old friends", "jokes", "photos"),
          places=("a little café downtown", "my parents' place", "the restaurant by the river",
                  "the community hall"),
          verdicts=("I couldn't stop laughing", "it was a bit awkward at first", "everybody cried a little",
                    "we talked until midnight",
                    "nobody wanted to go home", "my uncle told the same story three times"),
          subject="family"),
)

PEOPLE = ("I", "my sister", "my brother", "my friend Tom", "my neighbour", "our teacher", "my dad",
          "my mum", "the guy next door", "my roommate", "we", "my boss", "a friend of mine",
          "my grandmother", "my cousin", "Anna from work", "the kids")
WHEN = ("yesterday", "last week", "this morning", "on Sunday", "a couple of days ago", "the other night",
        "last summer", "over the weekend", "back in college", "just last month", "on Friday evening")
OPENERS = ("So", "Well,", "Okay, so", "Honestly,", "You know,", "Actually,", "Anyway,", "I mean,",
           "Basically,", "Look,", "Right, so", "And then", "Funny thing is,")
ASIDES = ("and honestly", "to be fair", "believe it or not", "if I'm being honest", "as you can imagine",
          "and I'm not kidding", "of course", "and this is the funny part", "weirdly enough",
          "surprisingly")
CONNECTIVES = ("but then", "and after that", "so in the end", "which meant", "and suddenly")
INTENSIFIERS = ("really", "pretty", "super", "absolutely", "kind of", "a little", "totally")
FEELINGS = ("happy", "tired", "nervous", "excited", "relieved", "confused", "hungry", "surprised",
            "annoyed", "calm")
ADJECTIVES = ("great", "strange", "brilliant", "exhausting", "funny", "weird", "lovely", "boring",
              "difficult", "fantastic", "chaotic", "peaceful")
SIZES = ("twice as big as", "half as big as", "way louder than", "much quieter than",
         "a lot busier than", "a lot smaller than", "more expensive than", "so much better than")
NUMBERS = ("two", "three", "four", "five", "ten", "fifteen", "twenty", "forty-five")
UNITS = ("minutes", "hours")
DIRECTIONS = ("just past", "right behind", "across from", "next to", "around the corner from",
              "up the hill from", "on the left side of", "on the right side of", "a short walk from")
LANDMARKS = ("the big bridge", "the church", "the post office", "the bus stop", "the old cinema",
             "the fountain", "the school")
STEPS = ("take the first left", "walk for about five minutes", "cross the street", "go up the stairs",
         "turn right at the lights", "keep going until you see the sign", "go through the gate")
QUESTIONS = ("Do you know what I mean?", "Can you believe that?", "What would you have done?",
             "Right?", "Does that make sense?", "Have you ever had a day like that?")


def _cap(s: str) -> str:
    return s[:1].upper() + s[1:]


def _finish(s: str, end: str = ".") -> str:
    """Capitalise, tidy spacing and punctuation, and end with ``end``."""
    s = re.sub(r"\s+", " ", s).strip()
    s = re.sub(r"\s+([,.!?])", r"\1", s)
    s = re.sub(r",+", ",", s).rstrip(",")
    if s[-1] not in ".!?":
        s += end
    return _cap(s)


def _subject_is_plural(person: str) -> bool:
    return person in ("we", "the kids")


class SentenceGenerator:
    """Deterministic stream of conversational sentences.

    ``SentenceGenerator(seed).sentence()`` returns one sentence (a str ending
    in ``.``, ``!`` or ``?``); :meth:`paragraph` a few sentences on one topic
    joined by spaces.  Two generators with the same seed produce the same
    sequence of calls' results.
    """

    def __init__(self, seed: int = 0):
        self.seed = seed
        self.rng = random.Random(seed)
        self._used: set[str] | None = None  # phrases already used in the current paragraph
        self._templates = (
            self._story, self._story_aside, self._list, self._opinion, self._question,
            self._directions, self._comparison, self._feeling, self._instructions,
            self._exclamation, self._contrast, self._quote,
        )

    # --- public ---------------------------------------------------------------

    def sentence(self, topic: str | Topic | None = None) -> str:
        """One sentence; on ``topic`` (a name from :data:`TOPICS`) or a random one."""
        return self.rng.choice(self._templates)(self._topic(topic))

    def paragraph(self, n_sentences: int = 5, topic: str | Topic | None = None) -> str:
        """``n_sentences`` sentences on one topic (random unless given), space-joined."""
        if isinstance(n_sentences, bool) or not isinstance(n_sentences, int) or n_sentences < 1:
            raise UserError(f"n_sentences must be a positive integer, got {n_sentences!r}")
        t = self._topic(topic)
        self._used = set()
        try:
            return " ".join(self.sentence(t) for _ in range(n_sentences))
        finally:
            self._used = None

    # --- helpers --------------------------------------------------------------

    def _topic(self, topic) -> Topic:
        if topic is None:
            return self._c(TOPICS)
        if isinstance(topic, Topic):
            return topic
        for t in TOPICS:
            if t.name == topic:
                return t
        raise UserError(f"unknown topic {topic!r}; choose from {', '.join(t.name for t in TOPICS)}")

    def _c(self, options):
        """A random option; inside a paragraph, one not used yet when possible."""
        if self._used is None:
            return self.rng.choice(options)
        fresh = [o for o in options if o not in self._used] or list(options)
        pick = self.rng.choice(fresh)
        self._used.add(pick)
        return pick

    def _maybe(self, p: float, text: str) -> str:
        return text if self.rng.random() < p else ""

    def _person(self) -> str:
        return self._c(PEOPLE)

    # --- templates ------------------------------------------------------------

    def _story(self, t: Topic) -> str:
        opener = self._maybe(0.6, self._c(OPENERS) + " ")
        when = self._c(WHEN)
        return _finish(f"{opener}{when} {self._person()} {self._c(t.did)}, and {self._c(t.verdicts)}")

    def _story_aside(self, t: Topic) -> str:
        return _finish(f"{self._c(OPENERS)} {self._c(WHEN)} {self._person()} {self._c(t.did)}, "
                       f"and {self._c(ASIDES)}, {self._c(t.verdicts)}")

    def _list(self, t: Topic) -> str:
        a, b, c = self.rng.sample(t.things, 3)
        lead = self._c(("There were", "We needed", "I ended up with", "You could see", "They had"))
        tail = self._maybe(0.5, f", and {self._c(('a whole lot of', 'way too many', 'some really nice'))} "
                                f"{self._c([x for x in t.things if x not in (a, b, c)])}")
        if tail:
            return _finish(f"{lead} {a}, {b}, {c}{tail}")
        return _finish(f"{lead} {a}, {b}, and {c}")

    def _opinion(self, t: Topic) -> str:
        form = self.rng.randrange(3)
        if form == 0:
            return _finish(f"I think {t.subject} is {self._c(INTENSIFIERS)} {self._c(ADJECTIVES)}, "
                           f"but {self._c(t.doing)} is a different story")
        if form == 1:
            return _finish(f"The thing about {t.subject} is, the last time {self._person()} tried "
                           f"{self._c(t.doing)}, {self._c(t.verdicts)}")
        return _finish(f"Personally, I love {self._c(t.doing)}, even if {self._c(t.verdicts)}")

    def _question(self, t: Topic) -> str:
        form = self.rng.randrange(4)
        if form == 0:
            return _finish(f"Have you ever been to {self._c(t.places)}", "?")
        if form == 1:
            return _finish(f"Can you imagine {self._c(t.doing)} for a whole day", "?")
        if form == 2:
            return _finish(f"Why does {t.subject} always end with {self._c(t.doing)}", "?")
        return self._c(QUESTIONS)

    def _directions(self, t: Topic) -> str:
        place = self._c(t.places)
        tail = self._maybe(0.5, ", you really can't miss it")
        return _finish(f"{_cap(place)} is {self._c(DIRECTIONS)} {self._c(LANDMARKS)}{tail}")

    def _comparison(self, t: Topic) -> str:
        return _finish(f"It was {self._c(SIZES)} I expected, and we spent maybe {self._c(NUMBERS)} "
                       f"{self._c(UNITS)} just {self._c(t.doing)}")

    def _feeling(self, t: Topic) -> str:
        p = self._person()
        be = "were" if _subject_is_plural(p) else "was"
        return _finish(f"{p} {be} {self._c(INTENSIFIERS)} {self._c(FEELINGS)} after {self._c(t.doing)}, "
                       f"{self._c(CONNECTIVES)} {self._c(t.verdicts)}")

    def _instructions(self, t: Topic) -> str:
        a, b, c = self.rng.sample(STEPS, 3)
        return _finish(f"First you {a}, then you {b}, and after that you just {c}")

    def _exclamation(self, t: Topic) -> str:
        return _finish(f"{self._c(('Oh my goodness', 'Wow', 'Seriously', 'No way', 'Honestly'))}, "
                       f"{self._c(t.verdicts)}", "!")

    def _contrast(self, t: Topic) -> str:
        first, second = self._c(t.verdicts), self._c(t.verdicts)
        while second == first:
            second = self.rng.choice(t.verdicts)
        return _finish(f"On the one hand {first}, but on the other hand {second}")

    def _quote(self, t: Topic) -> str:
        p = self._person()
        verb = self._c(("said", "told me", "kept saying", "just looked at me and said"))
        return _finish(f"And {p} {verb}, {self._c(('you know what', 'listen', 'okay', 'wait'))}, "
                       f"{self._c(t.verdicts)}")
