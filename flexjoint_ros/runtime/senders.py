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
the plant publishes: ``answers``, with the samples published so far), each command is matched to
a sample published within the last ``answer_horizon`` that no command has answered yet, or to
one a silent sender still owes: one sender never runs out of them, however late its commands
come (a burst of held-back commands makes up what it owed), while a second sender's commands
find none. A sample left unanswered while commands kept coming is forgiven: a loaded
controller that skips samples (a backlog, a depth-1 reader) would otherwise bank a deficit for
the second sender to make up first (at 8 % skipped, a second sender at 200 Hz was held
0.2-0.4 s after its first message, against the surplus over the last second it replaced).

Where the messages carry a sample stamp (``joint_states``) the stamps tell
too, and more surely: one plant's stamps advance by whole samples from one
start (one phase of the sample clock), so a stamp that does not advance or
comes at another phase is out of sequence. A restarted plant makes one such
step and then keeps to its new clock; two plants make one at nearly every
message, however many of them a depth-1 reader drops.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

__all__ = ["SenderWatch"]


@dataclass
class SenderWatch:
    """Whether two senders are sending, from what arrives at ``sample_time``.

    :meth:`arrived` at each message. Stamped messages: :attr:`several` from the
    ``stamp_events``-th stamp out of sequence within ``window`` until a full
    window has none. Answers (``answers``): from the ``surplus_limit``-th command
    within ``answer_window`` that found no unanswered sample (module doc), until an
    ``answer_window`` passes without one. A second sender at any rate is seen within
    ``surplus_limit`` of its messages beyond the samples the first left unanswered
    in the last ``answer_horizon``; a stamped one within three of its messages.
    """

    sample_time: float
    window: float = 0.02
    several: bool = False
    #: when :attr:`several` last became True (the clock of :meth:`arrived`), and how often
    since: float | None = None
    episodes: int = 0
    #: out-of-sequence stamps within a window that mean a second sender
    stamp_events: int = 3
    #: answers: commands that found no unanswered sample within ``answer_window``, that mean a second sender
    surplus_limit: int = 2
    answer_window: float = 0.1
    #: answers: how long a published sample waits for its command, s; beyond it the sample is forgiven
    #: if commands kept coming, and owed if none came (the sender was silent: a stall, a network
    #: holding its messages back, delivered at once later). Longer: a second sender slower than the
    #: first's skipped samples is seen later; shorter: a loaded executor's bunched callbacks look like two
    answer_horizon: float = 0.005
    answers: bool = False
    _messages: int = 0
    _samples: int = 0
    #: answers: when each published, unanswered sample was seen (oldest first)
    _unanswered: deque[float] = field(default_factory=deque)
    #: answers: samples past the horizon published while no command came (a silent sender owes them)
    _owed: int = 0
    _last_command: float = -math.inf
    #: answers: when a command found no sample to answer, within answer_window
    _extra: deque[float] = field(default_factory=deque)
    _odd: deque[float] = field(default_factory=deque)
    _last_stamp: int | None = None
    _calm_from: float | None = None

    def _count(self, now: float, samples: int, command: bool) -> None:
        """Answers: the samples published by ``now``, and a command that arrived then (``command``)."""
        for _ in range(max(0, samples - self._samples)):
            self._unanswered.append(now)
        self._samples = max(self._samples, samples)
        u = self._unanswered
        horizon = self.answer_horizon
        while u and u[0] < now - horizon:
            # Its command is late. Commands kept coming well after it was published (half the horizon:
            # the ones in flight then have landed): skipped, the sender moved past it; forgiven.
            # None came: the sender is silent (stalled, held back), and still owes it.
            if u.popleft() > self._last_command - horizon / 2:
                self._owed += 1
        if command:
            self._last_command = now
            if self._owed:
                self._owed -= 1  # late answers come in order, the oldest first
            elif u:
                u.popleft()  # in order: one sender answers the oldest it has not answered
            else:
                self._extra.append(now)
        while self._extra and self._extra[0] <= now - self.answer_window:
            self._extra.popleft()

    def _evidence(self) -> tuple[bool, bool]:
        """(a second sender shows now, the last window was calm), by this watch's kind of evidence."""
        if self.answers:
            return len(self._extra) >= self.surplus_limit, not self._extra
        return len(self._odd) >= self.stamp_events, not self._odd

    def arrived(self, now: float, stamp_ns: int | None = None, *, samples: int = 0) -> bool:
        """A message came at ``now`` (with its sample stamp, if it has one; answers: with the
        number of samples published so far); returns :attr:`several`."""
        self._messages += 1
        if self.answers:
            self._count(now, samples, command=True)
        return self.update(now, stamp_ns=stamp_ns)

    def update(self, now: float, *, samples: int | None = None, stamp_ns: int | None = None) -> bool:
        """Forget what is older than the window (call it between messages too); returns :attr:`several`."""
        if self.answers and samples is not None:
            self._count(now, samples, command=False)
        if stamp_ns is not None:
            last, self._last_stamp = self._last_stamp, stamp_ns
            ts = round(self.sample_time * 1e9)
            if last is not None and (stamp_ns <= last or (stamp_ns - last) % ts):
                self._odd.append(now)
        while self._odd and self._odd[0] <= now - self.window:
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
