"""EgoSim: a synthetic crowd seen from a walking robot, the embedded default benchmark."""
