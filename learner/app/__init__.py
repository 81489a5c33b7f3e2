"""The application around the algorithm: configuration and presets, the training driver, checkpoints,
metrics, evaluation, plots and the ``phased-amp`` command line."""
