"""Training side of the harness: config, algorithms, one training loop, MLflow tracking, grids."""
