"""handctl: operator tool for tendon-driven biomimetic robotic hands."""

__version__ = "0.1.0"
