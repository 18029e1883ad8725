"""litmap mapping package."""
