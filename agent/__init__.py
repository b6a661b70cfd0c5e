"""The brain: the DQN learner (torch), evaluation, checkpoints, ONNX export and the torch-free runtime."""
