"""litmap recorder package."""
