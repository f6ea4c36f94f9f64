"""The physics server: PX4 simulator protocol, pacing and lockstep, sensors, Zenoh truth."""
