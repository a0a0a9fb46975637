"""phasedna service."""
