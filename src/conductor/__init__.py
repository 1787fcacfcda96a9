"""Conductor: an edge-assisted world model for connected autonomous vehicles.

The package is organised by stage of the data flow (see ``DESIGN.md`` §2 in the
shared design notes and ``docs/architecture.md``): ``core`` holds contracts and
geometry, ``sim`` the LiDAR locale simulator.
"""

__version__ = "0.1.0"
