"""phasedna numerical core."""
