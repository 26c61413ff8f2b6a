"""Start-up waits of the nodes: logged as normal (INFO) unless they last, and publishers whose first messages
wait for their subscribers.

The control topics are volatile (msgs_doc/contract.yaml): a subscription hears only what is published after
its publisher has matched it. So that no consumer misses the first messages of a run, whatever the start order,
a `MatchedPublisher` holds what it is given until its subscribers are matched: the number its node's
`wait_for` names (what a launcher knows will come: the policy, a recorder) and every subscriber of the topic
the graph already shows (one the publisher has not matched yet: discovery is not symmetric). A subscriber the
graph shows that never matches (a QoS mismatch) holds it at most MATCH_GRACE_S.
"""
from __future__ import annotations

import time
from collections import deque

WAIT_LOG_S = 10.0
"""Seconds between two 'still waiting' lines."""
WAIT_WARN_S = 30.0
"""A start-up wait is normal (INFO) up to this many seconds; a longer one is logged as a warning."""
MATCH_GRACE_S = 3.0
"""Seconds a publisher waits for a subscriber the graph shows but it has not matched (a QoS mismatch never
matches: it then goes on, with a warning naming the topic)."""


class WaitLog:
    """What a node waits for, logged at INFO once the wait has lasted `quiet_s` and then every WAIT_LOG_S, at
    WARN once it lasts longer than WAIT_WARN_S; `done()` logs how long it took if it was logged at all. A wait
    shorter than `quiet_s` (discovery, the next feed value) logs nothing."""

    def __init__(self, logger, what: str, quiet_s: float = 1.0):
        self.logger, self.what, self.quiet_s = logger, what, quiet_s
        self.t0: float | None = None
        self._logged_at = -float("inf")
        self._warned = False

    def waiting(self, detail: str) -> None:
        now = time.monotonic()
        if self.t0 is None:
            self.t0 = now
        waited = now - self.t0
        if waited < self.quiet_s:
            return
        if waited > WAIT_WARN_S and not self._warned:
            self._warned, self._logged_at = True, now
            self.logger.warning(f"{self.what}: still waiting after {waited:.0f} s (over {WAIT_WARN_S:g} s) for {detail}")
        elif now - self._logged_at >= WAIT_LOG_S:
            self._logged_at = now
            self.logger.info(f"{self.what}: waiting for {detail} ({waited:.0f} s so far)")

    def done(self) -> None:
        if self.t0 is not None and self._logged_at > -float("inf"):
            self.logger.info(f"{self.what}: done waiting after {time.monotonic() - self.t0:.1f} s")
        self.t0, self._logged_at, self._warned = None, -float("inf"), False


def parse_wait_for(text: str, own: tuple[str, ...], others: tuple[str, ...] = ()) -> dict[str, int]:
    """`wait_for:="action:2,belief:1"` as {topic: subscriber count} for the node's own output topics `own`.
    Entries for `others` (outputs of the other node of a composed process, which gets the same command line)
    are skipped; any other entry is a ValueError naming the topics it may name."""
    out = {}
    for item in filter(None, (x.strip() for x in str(text).split(","))):
        topic, _, n = item.partition(":")
        topic = topic.strip()
        if topic not in own + others or not n.strip().isdigit():
            raise ValueError(f"wait_for: {item!r} is not <{'|'.join(own)}>:<count>")
        if topic in own:
            out[topic] = int(n)
    return out


class MatchedPublisher:
    """A publisher that holds its messages (in order, serialized, up to its QoS depth) until its subscribers
    are matched (`want` of them, and every one the graph shows, the latter at most MATCH_GRACE_S); from then on
    it publishes straight through. `held` counts what it held."""

    def __init__(self, node, msg_type, topic: str, qos, want: int = 0):
        self.node, self.want = node, int(want)
        self.pub = node.create_publisher(msg_type, topic, qos)
        self.topic_name = self.pub.topic_name
        self.open = False
        self.held = 0
        self._queue: deque[bytes] = deque(maxlen=qos.depth)
        self._timer = None
        self._unmatched_since: float | None = None
        self._wait = WaitLog(node.get_logger(), f"holding the first {self.topic_name}")

    def publish(self, msg) -> None:
        """Publish `msg` (a message, or its serialized bytes) now, or hold it until the subscribers are matched."""
        if self.open or self._ready():
            return self.pub.publish(msg)
        from rclpy.serialization import serialize_message

        self._queue.append(msg if isinstance(msg, bytes) else serialize_message(msg))
        self.held += 1
        if self._timer is None:
            self._timer = self.node.create_timer(0.01, self._on_timer)

    def get_subscription_count(self) -> int:
        return self.pub.get_subscription_count()

    def wait_for_all_acked(self, timeout):
        return self.pub.wait_for_all_acked(timeout)

    def destroy(self) -> None:
        if self._timer is not None:
            self.node.destroy_timer(self._timer)
            self._timer = None
        self.node.destroy_publisher(self.pub)

    def _ready(self) -> bool:
        matched = self.pub.get_subscription_count()
        if matched < self.want:
            self._wait.waiting(f"{self.want} subscribers (wait_for; {matched} matched so far)")
            return False
        graph = self.node.count_subscribers(self.topic_name)
        if matched < graph:
            now = time.monotonic()
            self._unmatched_since = self._unmatched_since or now
            if now - self._unmatched_since < MATCH_GRACE_S:
                return False
            self.node.get_logger().warning(f"publishing {self.topic_name} although {graph - matched} subscriber(s) on "
                                           f"the graph did not match within {MATCH_GRACE_S:g} s (QoS mismatch?)")
        self._release()
        return True

    def _on_timer(self) -> None:
        if not self.open:
            self._ready()

    def _release(self) -> None:
        self.open = True
        self._wait.done()
        if self._timer is not None:
            self.node.destroy_timer(self._timer)
            self._timer = None
        while self._queue:
            self.pub.publish(self._queue.popleft())
