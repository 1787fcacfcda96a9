"""The closed loop (issue #21): vehicles that drive on the world model.

In progress: the ego's planner (``planner``) and what it checks (``obstacles``); the
runner on one simulated clock, the scenarios, methods and metrics are not built yet
(``docs/status.md``).
"""
