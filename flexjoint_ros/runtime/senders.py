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

Where the messages carry a sample stamp (``joint_states``) the stamps tell
too, and more surely: one plant's stamps advance by whole samples from one
start (one phase of the sample clock), so a stamp that does not advance or
comes at another phase is out of sequence. A restarted plant makes one such
step and then keeps to its new clock; two plants make one at nearly every
message, however many of them a depth-1 reader drops.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

__all__ = ["OWN_HOLD_S", "OwnSenderWatch", "SenderWatch"]

#: How long a watch against an own sender holds after the last message it did not send, s.
OWN_HOLD_S = 0.25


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
