"""icenav.guidance."""
