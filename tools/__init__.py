"""Developer tools that are not part of the installed `litmap` (training the enhancement model)."""
