"""fedv2g package."""
