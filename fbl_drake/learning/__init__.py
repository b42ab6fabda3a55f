"""Learning from rollouts: requests and batches, rollout workers (serial, processes, Ray),
the learning problem, learners and checkpoints."""
