"""JSON Schemas of the physics server's Zenoh payloads (package data: `truth_state.json`)."""
