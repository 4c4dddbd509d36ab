"""How many sources send on one of the loop's topics, judged by what arrives, not by the DDS graph.

The graph lists publishers that send nothing (an idle ``ros2 topic pub``, a tool
that opens a publisher) and, for about 20 s, a killed process's (its
participant's lease): counting it held the loop at 0 V for a silent publisher
and for the first 20 s of a restarted plant. What arrives is the evidence: one
sender of ``joint_states`` or ``motor_voltage`` sends at most one message per
sample (the plant one per sample; the controller one per measurement), so
more than that over a short window is a second sender.

rclpy 7.1.6's EventsExecutor, which the nodes use, gives a callback no message
info (a callback taking it fails with ``SystemError``), so neither a publisher's
sequence numbers nor its source timestamps can tell two senders apart; their
rest does: what each sender sends says who it is.

Where the messages answer samples (``motor_voltage``: one command per sample
the plant publishes: ``answers``, with the samples published so far), the count is against the
samples: one sender's commands never outnumber them, however late they come --
a burst of held-back commands only makes up what was owed, so it never rises
above the surplus of the last second -- while a second sender's add up.

Where the sender is composed in the listener's own process (the controller beside its plant),
what it sent is known: a message that is not among the ones it sent is another sender's, at the
first one and whatever its rate (:class:`OwnSenderWatch`). Counting remains for a sender in another
process.

Where the sender is in another process, its commands say whom they answer: the controller
writes a tag of the sample each command answers (a hash of its stamp) into the lowest
:data:`TAG_BITS` bits of the double (:func:`tag_command`; at most 2**-32 of the value, under
2 nV at 10 V, far below any amplifier's resolution; a lockstep run then differs from the offline
loop, which has no tags, by up to 7.4e-10 rad over a minute, against 3e-11 without them:
benchmarks/bench_nodes.py), and the plant looks the tag up among its
last :data:`TAG_SAMPLES` samples (:class:`TagWatch`). A command whose tag answers none of them is
another sender's, at its first message and whatever its rate, once the tagged sender has shown
itself; a plain Float64 from a script or another controller carries no such tag. This needs no
message info, which rclpy 7.1.6's EventsExecutor does not give; its single-threaded executor,
which does (publication sequence numbers), cost the separate plant 2.4 times the CPU per sample
here (743 against 314 us).

Where the messages carry a sample stamp (``joint_states``) the stamps tell
too, and more surely: one plant's stamps advance by whole samples from one
start (one phase of the sample clock), so a stamp that does not advance or
comes at another phase is out of sequence. A restarted plant makes one such
step and then keeps to its new clock; two plants make one at nearly every
message, however many of them a short reader queue drops.
"""

from __future__ import annotations

import struct
from collections import deque
from dataclasses import dataclass, field

__all__ = [
    "OWN_HOLD_S",
    "TAG_BITS",
    "TAG_SAMPLES",
    "OwnSenderWatch",
    "SenderWatch",
    "TagWatch",
    "command_tag",
    "stamp_tag",
    "tag_command",
]

#: How long a watch against an own sender holds after the last message it did not send, s.
OWN_HOLD_S = 0.25

#: The low mantissa bits of a command that carry the tag of the sample it answers: a change of at
#: most 2**(TAG_BITS - 52) of the value.
TAG_BITS = 20
_TAG_MASK = (1 << TAG_BITS) - 1
#: The plant's samples a tag may answer: the newest ones it published, however long ago (a stalled
#: plant publishes none, and the commands it reads on resume answer the samples before the stall).
TAG_SAMPLES = 500
#: Tagged commands in a row that show a tagging sender (a random double's low bits answer one of
#: the last 500 samples about once in 2000; three in a row, once in 8e9).
TAG_ADOPT = 3
_BITS = struct.Struct("<Q")
_DOUBLE = struct.Struct("<d")


def stamp_tag(stamp_ns: int) -> int:
    """The tag of the sample stamped ``stamp_ns``: its top :data:`TAG_BITS` bits after a
    multiplicative (Fibonacci) hash, so that consecutive samples' tags differ in many bits; never 0."""
    tag = ((stamp_ns * 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF) >> (64 - TAG_BITS)
    return tag or 1  # 0 is what every round value (1.0, 2.5, a script's) carries: it answers no sample


def _bits(value: float) -> int:
    bits: int = _BITS.unpack(_DOUBLE.pack(value))[0]
    return bits


def tag_command(volts: float, stamp_ns: int) -> float:
    """``volts`` with the tag of the sample stamped ``stamp_ns`` in its lowest :data:`TAG_BITS`
    bits, never larger in magnitude (a command at the limit stays within it): the bits of a
    positive double order as its values do, so the tagged magnitude is taken one tag step down
    where setting the bits would have raised it. 0 V stays exactly 0 V (what a script compares
    with, and the hold's own voltage from any sender: :class:`TagWatch` judges it nobody's)."""
    if volts == 0.0 or volts != volts or volts in (float("inf"), float("-inf")):
        return volts  # 0 V, or not a command the plant takes (it refuses it): nothing to say
    bits = _bits(volts)
    sign, mag = bits & (1 << 63), bits & ~(1 << 63)
    tagged = (mag & ~_TAG_MASK) | stamp_tag(stamp_ns)
    if tagged > mag and mag > _TAG_MASK:
        tagged -= _TAG_MASK + 1
    out: float = _DOUBLE.unpack(_BITS.pack(sign | tagged))[0]
    return out


def command_tag(volts: float) -> int | None:
    """The tag a command carries, or None for 0 V, which carries none."""
    if volts == 0.0:
        return None
    return _bits(volts) & _TAG_MASK


@dataclass
class SenderWatch:
    """Whether two senders are sending, from what arrives at ``sample_time``.

    :meth:`arrived` at each message. Stamped messages: :attr:`several` from the
    ``stamp_events``-th stamp out of sequence within ``stamp_memory`` until a
    full window has none (a second plant makes two per message it sends: its
    own, and the next of the first's; a restart makes one). Answers (``answers``): from the moment the commands
    outnumber the samples by ``surplus_limit`` more than they ever did over the
    last ``memory`` seconds, until a window passes in which they gain at most one.
    At 1 kHz a second sender at 500 messages/s is seen within 10 ms either way;
    a stamped one at 10 Hz or more by its second message (by its third, where
    its stamps keep the first's phase).
    """

    sample_time: float
    window: float = 0.02
    several: bool = False
    #: when :attr:`several` last became True (the clock of :meth:`arrived`), and how often
    since: float | None = None
    episodes: int = 0
    #: out-of-sequence stamps within a window that mean a second sender
    stamp_events: int = 3
    #: how long an out-of-sequence stamp counts, s: longer than the window, so that a second plant
    #: at a few hertz adds up (at 50 Hz its messages come a whole 20 ms window apart)
    stamp_memory: float = 0.25
    #: answers: commands beyond the samples, over the last ``memory`` seconds' most, that mean a second sender
    surplus_limit: int = 3
    memory: float = 1.0
    answers: bool = False
    _messages: int = 0
    _surplus: int = 0
    _recent: deque[tuple[float, int]] = field(default_factory=deque)
    _highs: deque[tuple[float, int]] = field(default_factory=deque)
    _window_start: int | None = None
    _odd: deque[float] = field(default_factory=deque)
    _last_stamp: int | None = None
    _calm_from: float | None = None

    def _note(self, now: float) -> None:
        """The surplus (commands - samples) at ``now``: the last window's as they came, and the most
        of the memory before it (a deque of decreasing surplus: its first is the most)."""
        self._recent.append((now, self._surplus))
        while self._recent and self._recent[0][0] <= now - self.window:
            t, v = self._recent.popleft()
            self._window_start = v
            while self._highs and self._highs[-1][1] <= v:
                self._highs.pop()
            self._highs.append((t, v))
        while self._highs and self._highs[0][0] < now - self.memory:
            self._highs.popleft()

    def _evidence(self) -> tuple[bool, bool]:
        """(a second sender shows now, the last window was calm), by this watch's kind of evidence."""
        if self.answers:
            shows = bool(self._highs) and self._surplus > self._highs[0][1] + self.surplus_limit
            calm = self._window_start is not None and self._surplus - self._window_start <= 1
            return shows, calm
        return len(self._odd) >= self.stamp_events, not self._odd

    def arrived(self, now: float, stamp_ns: int | None = None, *, samples: int = 0) -> bool:
        """A message came at ``now`` (with its sample stamp, if it has one; answers: with the
        number of samples published so far); returns :attr:`several`."""
        self._messages += 1
        return self.update(now, samples=samples, stamp_ns=stamp_ns)

    def update(self, now: float, *, samples: int | None = None, stamp_ns: int | None = None) -> bool:
        """Forget what is older than the window (call it between messages too); returns :attr:`several`."""
        if self.answers and samples is not None:
            self._surplus = self._messages - samples
            self._note(now)
        if stamp_ns is not None:
            last, self._last_stamp = self._last_stamp, stamp_ns
            ts = round(self.sample_time * 1e9)
            if last is not None and (stamp_ns <= last or (stamp_ns - last) % ts):
                self._odd.append(now)
        while self._odd and self._odd[0] <= now - self.stamp_memory:
            self._odd.popleft()
        shows, calm = self._evidence()
        if not self.several:
            if shows:
                self.several, self.since, self._calm_from = True, now, None
                self.episodes += 1
        elif not calm:
            self._calm_from = None
        elif self._calm_from is None:
            self._calm_from = now
        elif now - self._calm_from >= self.window:  # a full window without evidence: one sender again
            self.several = False
        return self.several

    @property
    def odd(self) -> int:
        """Stamps out of sequence in the window, as of the last call."""
        return len(self._odd)


@dataclass
class OwnSenderWatch:
    """Whether another sender sends beside one whose messages were seen going out (a controller
    composed in the plant's process): each message that arrives is looked for among the ones sent
    and not yet arrived, oldest first (one writer's messages arrive in order; those skipped were
    lost). One that is not there is another sender's, at its first message and at any rate. Only a
    message equal byte for byte to one of the own sender's still in flight passes for its own,
    and that own one, arriving after, then does not: another sender is seen one message later.

    :attr:`several` from that message until ``hold_for`` seconds pass without another.
    """

    hold_for: float = OWN_HOLD_S
    several: bool = False
    #: when :attr:`several` last became True (the clock of :meth:`arrived`), and how often
    since: float | None = None
    episodes: int = 0
    #: messages that were not the own sender's
    foreign: int = 0
    _last: float = float("-inf")

    def arrived(self, now: float, data: bytes, sent: deque[bytes]) -> bool:
        """A message ``data`` came at ``now``; ``sent``: the own sender's not yet arrived, oldest
        first (the ones up to this one are taken off it). Returns :attr:`several`."""
        try:
            i = sent.index(data)
        except ValueError:
            self.foreign += 1
            self._last = now
            if not self.several:
                self.several, self.since = True, now
                self.episodes += 1
        else:
            for _ in range(i + 1):
                sent.popleft()
        return self.update(now)

    def update(self, now: float) -> bool:
        """Release once ``hold_for`` has passed since the last foreign message; returns :attr:`several`."""
        if self.several and now - self._last >= self.hold_for:
            self.several = False
        return self.several


@dataclass
class TagWatch:
    """Whether another sender sends beside a controller that tags its commands
    (:func:`tag_command`), judged in a process of its own: :meth:`published` at each sample, with
    its stamp; :meth:`arrived` at each command. A command is the tagging sender's where its tag
    answers one of the last :data:`TAG_SAMPLES` samples; :data:`TAG_ADOPT` of them in a row show
    that sender, until ``hold_for`` seconds pass without one. While it shows, a command whose tag
    answers none of them is another sender's (:attr:`foreign`), at its first message: :attr:`several`
    from it until ``hold_for`` seconds pass without another. 0 V is nobody's (:func:`command_tag`),
    but it keeps a tagging sender shown: a controller frozen by the hold answers each sample with
    0 V, and stays the sender it is for as long as it does.

    A sender alone, tagged or not, is never held: a controller that does not tag is judged by
    :class:`SenderWatch`'s count, and once the tagged one has stopped it is the one sender.
    """

    hold_for: float = OWN_HOLD_S
    several: bool = False
    since: float | None = None
    episodes: int = 0
    foreign: int = 0
    _tags: dict[int, int] = field(default_factory=dict)
    _order: deque[int] = field(default_factory=deque)
    _run: int = 0
    _last_own: float = float("-inf")
    _last_foreign: float = float("-inf")

    def published(self, stamp_ns: int) -> None:
        """The plant published the sample stamped ``stamp_ns``."""
        tag = stamp_tag(stamp_ns)
        self._order.append(tag)
        self._tags[tag] = self._tags.get(tag, 0) + 1
        if len(self._order) > TAG_SAMPLES:
            old = self._order.popleft()
            if (n := self._tags[old] - 1) == 0:
                del self._tags[old]
            else:
                self._tags[old] = n

    @property
    def tagged(self) -> bool:
        """A tagging sender shows (as of the last call)."""
        return self._run >= TAG_ADOPT

    def is_foreign(self, now: float, volts: float) -> bool:
        """Judge a command that came at ``now``; True: another sender's (counted, and held)."""
        self.update(now)
        tag = command_tag(volts)
        if tag is None:
            if self._run:
                self._last_own = now  # (the frozen controller's 0 V, or another's: not foreign either way)
            return False
        if tag in self._tags:
            self._run, self._last_own = self._run + 1, now
            return False
        if not self.tagged:
            self._run = 0
            return False
        self.foreign += 1
        self._last_foreign = now
        if not self.several:
            self.several, self.since = True, now
            self.episodes += 1
        return True

    def arrived(self, now: float, volts: float) -> bool:
        """A command ``volts`` came at ``now``; returns :attr:`several`."""
        self.is_foreign(now, volts)
        return self.several

    def update(self, now: float) -> bool:
        """Forget a tagging sender silent (no tagged command, no 0 V) for ``hold_for``; release
        ``hold_for`` after the last foreign command; returns :attr:`several`."""
        if self._run and now - self._last_own >= self.hold_for:
            self._run = 0
        if self.several and now - self._last_foreign >= self.hold_for:
            self.several = False
        return self.several
