"""The neural networks the actors and the learner share (policy, value, discriminator) and the running
observation normaliser."""
