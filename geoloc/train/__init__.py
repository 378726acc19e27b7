"""Training the registration model: simulated towns, the training cache, samples, the trainer, evaluation."""
