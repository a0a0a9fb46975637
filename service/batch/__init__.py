"""Batch work over mesh collections: ``phasedna index`` (indexing)."""
