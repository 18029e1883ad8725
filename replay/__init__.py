"""litmap replay package."""
