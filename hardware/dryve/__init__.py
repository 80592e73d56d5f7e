"""dryve."""
