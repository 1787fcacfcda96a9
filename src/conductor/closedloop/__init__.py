"""The closed loop (issue #21): vehicles that drive on the world model.

``planner`` (the ego's) and what it checks (``obstacles``); ``scenarios`` (LTAP/OD,
SCP, the blind overtake) and the overtake's manoeuvre (``overtake``); ``runner`` (one
simulated 20 Hz clock); the methods (``methods``: the Oracle, the feature-level edge
in ``edge_source``, late fusion and ego-only in ``late_source``, the CMP-class per-AV
arm in ``cmp_source``) on one perception (``sensing``); ``metrics``, ``matrix`` and
``animation``. ``reproduce``'s closed-loop section lives in
``eval.experiments.closed_loop``; what is still open is in ``docs/status.md``.
"""
