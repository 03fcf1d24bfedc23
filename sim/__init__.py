"""The pybullet world: scenes, unicycle RGB-D agent, scripted expert."""
