"""litmap calib package."""
