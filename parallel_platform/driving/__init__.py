"""Driving-simulator input: reference profiles, washout cueing, scenarios, game telemetry."""
