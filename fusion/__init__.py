"""litmap fusion package."""
