"""Trajectories, schedules and the grasp controllers (pure state machines over readings)."""
