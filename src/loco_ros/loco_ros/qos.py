"""QoS profiles by role (docs/interfaces.md, "QoS"): the rclpy form of `loco_core.topics.QOS_ROLES`.

The reasons for each role:
- STREAM, per-sample topics. RELIABLE: a reliable publisher matches every subscriber and no
  sample of the 1 kHz loop is lost between matched endpoints (lock-step and recordings depend
  on it). Depth 1000 = 1 s at 1 kHz: how long a subscriber (the recorder, in a process of its
  own) may stall before a KEEP_LAST writer has to drop what it has not acknowledged. VOLATILE: a late joiner gets no
  old samples as new ones.
- LATEST, the estimator's, controller's and sim's own inputs (stream_subscription): a
  consumer that falls behind works on the newest sample instead of a backlog (in real time an
  overrun then costs the periods it lasted, not a growing delay). Lock-step loses nothing: it
  has at most one sample per topic in flight. RELIABLE matches the STREAM writers.
- LATCHED, state rather than a stream (notch, scenario text): a node that starts later gets
  the current value at once.
- CLOCK, the /clock publisher: only the newest time matters; reliable so that it also
  matches reliable readers (rclpy's own time source subscribes best-effort, depth 1, which a
  reliable writer serves).
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from loco_core.topics import BY_NAME, QOS_ROLES, QosSpec


def profile(spec: QosSpec) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local else DurabilityPolicy.VOLATILE,
    )


STREAM = profile(QOS_ROLES["stream"])
LATEST = profile(QOS_ROLES["latest"])
LATCHED = profile(QOS_ROLES["latched"])
CLOCK = profile(QOS_ROLES["clock"])
BY_ROLE = {"stream": STREAM, "latest": LATEST, "latched": LATCHED, "clock": CLOCK}


def topic_qos(topic: str) -> QoSProfile:
    """The profile of a graph topic by its table name; topics outside the table are streams."""
    entry = BY_NAME.get(topic)
    return BY_ROLE[entry.qos] if entry is not None else STREAM
