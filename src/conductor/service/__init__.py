"""The edge as a networked service: contributors, edge and recipients as processes
over ZeroMQ on loopback, with authenticated uplink, selective uplink and metrics."""
