"""The closed loop's tracking input: the live bird's pose from the lab's motion capture.

- :mod:`~controller.tracking.source`: the :class:`TrackingSource` seam and the table
  from URL scheme to source (``lsl://`` Lab Streaming Layer, ``sim://`` simulated birds);
- :mod:`~controller.tracking.proc`: the tracker process that reads the source off the
  real-time path, screens each sample (:mod:`~controller.tracking.screen`) and publishes
  the newest one through a seqlock (:mod:`~controller.tracking.buffer`);
- :mod:`~controller.tracking.live`: the content side: the newest sample read right
  before a slot is computed (or the logged one, in replay);
- :mod:`~controller.tracking.lsl_serve`: a local LSL outlet replaying a ``sim://``
  bird (tests, benchmarks, trying a rig without a mocap system).

See docs/rig.md, "Closed loop".
"""
