"""Training litmap's low-light enhancement model (`make train-enhancer`); needs the `train` extra (PyTorch)."""
