"""Baselines of Table 1 rebuilt in JAX (issue 8): their models, training and 3D lifting."""
