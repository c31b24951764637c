"""The PyBullet-simulated hand (the embedded default backend)."""
