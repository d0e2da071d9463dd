"""icenav.simulation."""
