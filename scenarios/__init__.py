"""Launching the stack, scripted hover scenarios, reports and sweeps."""
