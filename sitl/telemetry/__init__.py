"""The telemetry side of tethersim: everything that reads Zenoh or MAVLink to show, record or relay it.

The physics server (the `sitl` package root) publishes the truth; the modules here consume it and the
autopilot's MAVLink: the MAVLink-to-Zenoh mirror, the `tethersim telemetry` tools, recording, the
dashboard, and the payload schemas that are the contract between the two sides.
"""
