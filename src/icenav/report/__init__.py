"""icenav.report."""
