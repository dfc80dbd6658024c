"""The repository's own tools: simulator, training, evaluation, benchmarks, demo."""
