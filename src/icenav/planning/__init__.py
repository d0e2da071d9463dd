"""icenav.planning."""
