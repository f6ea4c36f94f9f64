"""The autopilot process: HAL over the HIL link, estimator, PD control, modes, GCS links. MAVLink only."""
