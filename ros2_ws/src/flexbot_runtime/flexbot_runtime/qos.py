"""QoS profiles that are part of the topic contract (DESIGN.md section 3).

``STREAM_QOS``: the per-sample topics (encoders, IMU, ground truth, motor command, /clock):
reliable, volatile, keep last 4000 (two seconds at 2 kHz), so a recorder or a servo in another
process that falls behind for a moment loses nothing (a recorder in its own process lost about
20 % of the samples at depth 200).
``ENCODER_QOS``: how the servo loop subscribes to the encoders: depth 1, it answers the newest
sample (in lockstep only one is ever in flight; a loop that fell behind the sim's wall-clock
stream skips the stale backlog instead of answering it sample by sample).
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

STREAM_DEPTH = 4000

STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)

ENCODER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
