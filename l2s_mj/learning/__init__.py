"""Learning room: oracle dataset generation, the 3D ConvNet, training and evaluation."""
